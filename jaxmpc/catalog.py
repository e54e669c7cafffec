"""The names a user picks from, without JAX.

The command line offers these names in its help and checks them while it
parses, before anything heavy is imported (``jaxmpc --help`` answers in well
under a second). Each is the one list of its kind: the modules that implement
the named things take their names from here (:data:`jaxmpc.gait.GAIT_NAMES`,
:data:`jaxmpc.joystick.PROFILES`, :data:`jaxmpc.params.STATE_WEIGHTS`), and
their tests check that every name has its implementation.

Public names:
  GAITS               gaits of the library (:func:`jaxmpc.gait.library_gait`).
  PROFILES            velocity profiles (:func:`jaxmpc.joystick.make_profile`).
  STATE_WEIGHT_SETS   MPC state weights (:func:`jaxmpc.params.with_state_weights`).
  SIMULATORS          what ``jaxmpc walk`` simulates with.
  ESTIMATORS          what the controller is handed as the state (:mod:`sims.closed_loop`).
  DTYPES              floating dtypes of the jobs.
  ROBOTS              the quadrupeds (:data:`jaxmpc.robots.ROBOTS`).
"""

__all__ = ["GAITS", "PROFILES", "STATE_WEIGHT_SETS", "SIMULATORS", "ESTIMATORS", "DTYPES", "ROBOTS", "DISPATCH"]

GAITS = ("walking_trot", "trot", "pacing", "bounding", "walk", "static")
"""The gait library (REFERENCE.md section 2): walking trot (eq. 18), trot, pacing, bounding, walk
(one foot at a time) and static (four feet down)."""

PROFILES = ("stand", "forward", "ramp_0.35", "ramp_0.5", "ramp_1.0", "ramp_1.5", "sideways", "turn", "forward_turn",
            "demo")
"""Named velocity profiles (REFERENCE.md section 2)."""

STATE_WEIGHT_SETS = ("seed", "later")
"""MPC state weights: the seed's (2020) and the original's later ones."""

SIMULATORS = ("mjx", "mujoco")
"""Batched MJX, or CPU MuJoCo for one robot."""

ESTIMATORS = ("perfect", "complementary")
"""State estimators: the simulator's true state (seed section 1), or :mod:`jaxmpc.estimator`'s
complementary filter on the IMU and the joint encoders."""

DTYPES = ("float32", "float64")
"""Floating dtypes: float32 (the GPU's) and float64 (reference comparisons)."""

DISPATCH = ("async", "sync")
"""JAX's CPU dispatch: ``async`` (its default: computations run on a worker thread) or ``sync`` (on the
calling thread; ``jax_cpu_enable_async_dispatch`` off, set before JAX starts)."""

ROBOTS = ("solo12", "go2")
"""The quadrupeds of example-robot-data the controller drives: Solo12 (the seed's) and Unitree Go2."""
