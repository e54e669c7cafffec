"""Shared pytest set-up.

float64 is on for the whole suite: most tests compare against Pinocchio, TSID
and OSQP in double precision. Tests of float32 behaviour pass float32 arrays
explicitly. The persistent compilation cache keeps repeated runs fast.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("JAXMPC_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
