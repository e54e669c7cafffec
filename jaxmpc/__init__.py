"""jaxmpc: differentiable, batched MPC for legged robots in JAX."""
