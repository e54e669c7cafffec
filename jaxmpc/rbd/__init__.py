"""Rigid-body kinematics and dynamics of a free-floating tree (Solo12), in JAX.

Convention (the one place it is stated; Pinocchio's free-flyer convention):

* ``q = [base position (3), base quaternion (x, y, z, w) (4), joint angles]``
  in the world frame (the seed's eq. 1), joints in Pinocchio's depth-first
  URDF order; for Solo12 ``FL_HAA, FL_HFE, FL_KFE, FR_*, HL_*, HR_*``.
* ``v = [base linear velocity (3), base angular velocity (3), joint
  velocities]`` with both base velocities in the BASE frame (the seed's eqs.
  9-10 convert the world-frame velocities of eq. 2 to these). ``a`` (the
  derivative of ``v``) is the base's spatial acceleration in its own frame.
* Spatial vectors are ``[linear; angular]``; forces ``[force; torque]``.
* MuJoCo differs (quaternion ``(w, x, y, z)``, linear velocity in world
  axes): convert at the boundary with :func:`from_mujoco` / :func:`to_mujoco`.

``frame`` arguments are static frame names: every link (``base_link``,
``FL_SHOULDER``, ``FL_FOOT``, ...), every joint (``FL_HAA``, ``FL_ANKLE``, ...)
and ``root_joint``; a tuple of names stacks the results. Functions take one
configuration: ``jax.vmap`` them for batches. All are safe under ``jit``,
``vmap`` and ``grad`` and keep the dtype of the model and inputs; the public
functions are jitted themselves (frame names and references static), so
calls outside ``jit`` run compiled code too.
"""

from jaxmpc.rbd.configuration import integrate, neutral
from jaxmpc.rbd.conventions import from_mujoco, to_mujoco
from jaxmpc.rbd.dynamics import (
    center_of_mass,
    centroidal_inertia,
    com_jacobian,
    com_velocity,
    crba,
    nonlinear_effects,
    rnea,
)
from jaxmpc.rbd.kinematics import (
    REFERENCES,
    forward_kinematics,
    frame_classical_acceleration,
    frame_classical_jdot_v,
    frame_jacobian,
    frame_jdot_v,
    frame_placement,
    frame_velocity,
)
from jaxmpc.rbd.model import Model, build_model, solo12_urdf_path, total_mass

__all__ = [
    "REFERENCES",
    "Model",
    "build_model",
    "solo12_urdf_path",
    "total_mass",
    "neutral",
    "integrate",
    "from_mujoco",
    "to_mujoco",
    "forward_kinematics",
    "frame_placement",
    "frame_velocity",
    "frame_classical_acceleration",
    "frame_jacobian",
    "frame_jdot_v",
    "frame_classical_jdot_v",
    "center_of_mass",
    "com_velocity",
    "com_jacobian",
    "crba",
    "rnea",
    "nonlinear_effects",
    "centroidal_inertia",
]
