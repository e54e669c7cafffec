"""Spatial algebra on arrays, in Pinocchio's ordering.

Motion vectors are ``[linear; angular]`` (a velocity ``[v; w]`` where ``v`` is
the velocity of the point at the origin of the coordinates), force vectors
``[force; torque]``. A placement ``(R, p)`` of frame ``b`` in frame ``a`` maps
``b`` coordinates to ``a`` coordinates, ``x_a = R x_b + p``. A spatial inertia
is the triple ``(m, h, I)``: mass, first moment ``h = m c`` and rotational
inertia about the coordinate origin; triples expressed in one frame add.
Every function broadcasts over leading axes.
"""

import jax.numpy as jnp

__all__ = [
    "skew",
    "quaternion_to_rotation",
    "axis_angle_rotation",
    "motion_cross",
    "force_cross",
    "inertia_in_frame",
    "inertia_apply",
]


def skew(w):
    """The matrix ``[w]x`` with ``[w]x u = w x u``, shape (..., 3, 3)."""
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def quaternion_to_rotation(quat):
    """Rotation matrix of a unit quaternion ``(x, y, z, w)`` (the seed's eq. 1 order).

    Uses the polynomial form valid for unit quaternions (as Eigen and
    Pinocchio do): no normalisation, so no square root under ``grad``.
    """
    x, y, z, w = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def axis_angle_rotation(axis, angle):
    """Rodrigues' formula for a unit ``axis`` (..., 3) and ``angle`` (...)."""
    c, s = jnp.cos(angle)[..., None, None], jnp.sin(angle)[..., None, None]
    eye = jnp.eye(3, dtype=c.dtype)
    return c * eye + s * skew(axis) + (1 - c) * axis[..., :, None] * axis[..., None, :]


def motion_cross(m1, m2):
    """Spatial cross product of motions ``m1 x m2`` (Featherstone's ``crm``)."""
    v1, w1 = m1[..., :3], m1[..., 3:]
    v2, w2 = m2[..., :3], m2[..., 3:]
    return jnp.concatenate([jnp.cross(w1, v2) + jnp.cross(v1, w2), jnp.cross(w1, w2)], -1)


def force_cross(m, f):
    """Spatial cross product of a motion and a force ``m x* f`` (Featherstone's ``crf``)."""
    v, w = m[..., :3], m[..., 3:]
    lin, ang = f[..., :3], f[..., 3:]
    return jnp.concatenate([jnp.cross(w, lin), jnp.cross(w, ang) + jnp.cross(v, lin)], -1)


def inertia_in_frame(mass, com, inertia, R, p):
    """Spatial inertia ``(m, h, I)`` in frame ``a`` of a body placed at ``(R, p)`` in ``a``.

    Args:
      mass: (...,) body mass.
      com: (..., 3) centre of mass in the body frame.
      inertia: (..., 3, 3) rotational inertia about the centre of mass, body axes.
      R, p: placement of the body frame in frame ``a``.
    Returns:
      ``(m, h, I)``: ``h = m c`` with ``c`` the centre of mass in ``a`` and ``I``
      the rotational inertia about the origin of ``a`` (parallel-axis theorem).
    """
    c = p + jnp.einsum("...ij,...j->...i", R, com)
    Ic = R @ inertia @ jnp.swapaxes(R, -1, -2)
    sc = skew(c)
    m = mass[..., None, None]
    return mass, mass[..., None] * c, Ic - m * (sc @ sc)


def inertia_apply(mass, h, inertia, motion):
    """The force (momentum) ``I V`` of a spatial inertia ``(m, h, I)`` and motion ``V``.

    ``[m v - h x w; I w + h x v]`` for ``V = [v; w]``.
    """
    v, w = motion[..., :3], motion[..., 3:]
    lin = mass[..., None] * v - jnp.cross(h, w)
    ang = jnp.einsum("...ij,...j->...i", inertia, w) + jnp.cross(h, v)
    return jnp.concatenate([lin, ang], -1)
