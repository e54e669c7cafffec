"""The simulator-side names a user picks from, without JAX or MuJoCo (see :mod:`jaxmpc.catalog`).

Public names:
  DISTURBANCES          kinds of disturbance, with the unit of their size (:mod:`sims.disturbances`).
  DEFAULT_DISTURBANCES  the kinds and sizes of the robustness table (:mod:`sims.robustness`).
  MODEL_ERRORS          whether the controller is told its inertial model error.
  PUSH_WINDOW, PUSH_DURATION   when a push starts and how long it lasts, by default.
  BENCHMARKS            ``jaxmpc bench NAME``: what each measures.
  TUNING_TASKS          ``jaxmpc tune --task NAME``: what each task's robots do (:mod:`sims.tuning_tasks`).
  GRADIENT_ESTIMATORS   ``jaxmpc tune --task NAME --gradient KIND``: the tuning gradient's estimators
                        (:class:`sims.tuning.Estimator`).
"""

__all__ = ["DISTURBANCES", "DEFAULT_DISTURBANCES", "MODEL_ERRORS", "PUSH_WINDOW", "PUSH_DURATION", "BENCHMARKS",
           "TUNING_TASKS", "GRADIENT_ESTIMATORS"]

DISTURBANCES = {
    "push": "impulse [N s] on the base, horizontal, in a random direction",
    "lateral_push": "impulse [N s] on the base, to the left or right of its heading (random side)",
    "friction": "foot/ground friction coefficient mu (> 0; replaces the set-up's)",
    "payload": "mass [kg] added at the base's centre of mass",
    "com_offset": "shift [m] of the base's centre of mass, horizontal, in a random direction",
    "torque_scale": "factor on every joint torque (1: nominal)",
    "noise": "state noise level: the true state the controller is handed, perturbed (multiples of NOISE_UNIT)",
    "sensor_noise": "sensor noise and bias level on the IMU and joint encoders, seen through the complementary "
                    "estimator (multiples of SENSOR_NOISE_UNIT and SENSOR_BIAS_UNIT)",
    "delay": "measurement delay [s] (rounded to whole control steps)",
    "steps": "height h_step [m] of the set-up's box steps, placed on random feet's tracks",
}
"""Kinds of disturbance a specification may name, with the unit of their size."""

DEFAULT_DISTURBANCES = {
    "lateral_push": (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
    "friction": (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
    "payload": (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
    "noise": (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0),
    "sensor_noise": (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0),
}
"""Kinds and sizes of the robustness table: lateral push impulse [N s], friction mu,
payload [kg], state noise level, sensor noise level; eight sizes each, so 128 seeds make
1024 runs per kind."""

MODEL_ERRORS = ("unknown", "known")
"""Whether the controller is told the inertial model error (payload, CoM offset)."""

PUSH_WINDOW = (2.0, 2.5)
"""A push starts at a time drawn uniformly in this window [s]."""
PUSH_DURATION = 0.1
"""How long a push lasts [s]."""

BENCHMARKS = {
    "qp": "the QP solver against OSQP on the MPC's problems: CPU latency, batched throughput, the floor",
    "rbd": "rigid-body dynamics (RNEA, CRBA, Jacobians) per second, batched, against Pinocchio",
    "rollout": "the closed loop against bare MJX physics at the same batch: steps per second",
    "robustness": "survival and tracking under pushes, friction, payload and noise, in batch",
}
"""``jaxmpc bench NAME`` -> what it measures."""

TUNING_TASKS = {
    "push_recovery": "3 s of walking trot: command steps from rest to 0.3-1 m/s, a turn on and off, a 1-3 N s lateral "
                     "push, friction 0.5-1, an untold 0-0.5 kg payload, the original's later MPC weights; tracking "
                     "error, height and tilt errors and a cost per fallen step",
}
"""``jaxmpc tune --task NAME`` -> what the task's robots do and how they are scored."""

GRADIENT_ESTIMATORS = {
    "first": "pathwise, through the truncated back-propagation windows",
    "zeroth": "zeroth-order, from antithetic pairs of robots on one scenario each",
    "mixed": "both from the same rollouts, by inverse variance, zeroth-order alone where they disagree",
}
"""The kinds of :class:`sims.tuning.Estimator`, with what each estimates the gradient from."""
