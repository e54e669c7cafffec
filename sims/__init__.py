"""MuJoCo and MJX models, environments and rollouts for jaxmpc."""
