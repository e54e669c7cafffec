"""The rigid-body model: a static tree with its numeric data as pytree leaves.

Bodies are stored level by level (the root, then every body at depth 1, then
depth 2, ...), so that each step of the forward recursion is one batched
operation over a contiguous slice; configuration and velocity indices follow
Pinocchio's depth-first joint order (see :mod:`jaxmpc.rbd`).
"""

import functools
import os

import jax.numpy as jnp
import numpy as np

from jaxmpc import assets
from jaxmpc.pytree import pytree_dataclass, static_field
from jaxmpc.rbd.urdf import parse_urdf

__all__ = ["Model", "build_model", "solo12_urdf_path", "total_mass"]

STANDARD_GRAVITY = 9.81
"""Gravity magnitude [m/s^2] of Pinocchio's and MuJoCo's default models."""


@pytree_dataclass
class Model:
    """A free-floating kinematic tree.

    Leaves (indexed by internal, level-ordered body ``b``):
      joint_rotation, joint_translation: (nbodies, 3, 3), (nbodies, 3):
        placement of body ``b``'s joint frame in its parent's frame (identity
        for the root).
      joint_axis: (nbodies, 3) unit joint axis in the joint frame (zero for
        the root).
      mass, com, inertia: (nbodies,), (nbodies, 3), (nbodies, 3, 3): mass [kg],
        centre of mass [m] and rotational inertia about it [kg m^2], in the
        body frame.
      frame_rotation, frame_translation: (nframes, 3, 3), (nframes, 3):
        placement of each frame in its body's frame.
      gravity: (3,) gravity acceleration in the world frame [m/s^2].

    Static:
      body_names, joint_names, frame_names: names; ``body_names[i]`` and
        ``joint_names[i]`` follow Pinocchio's joint order (root first), i.e.
        the order of outputs of :func:`forward_kinematics`.
      parent: parent of each internal body (-1 for the root).
      level_sizes: number of bodies at each depth, root level first.
      order: Pinocchio index (0 = root) of each internal body.
      revolute: per internal body, whether its joint is revolute (else
        prismatic; ignored for the root).
      frame_body: internal body carrying each frame.
    """

    joint_rotation: jnp.ndarray
    joint_translation: jnp.ndarray
    joint_axis: jnp.ndarray
    mass: jnp.ndarray
    com: jnp.ndarray
    inertia: jnp.ndarray
    frame_rotation: jnp.ndarray
    frame_translation: jnp.ndarray
    gravity: jnp.ndarray
    body_names: tuple = static_field()
    joint_names: tuple = static_field()
    frame_names: tuple = static_field()
    parent: tuple = static_field()
    level_sizes: tuple = static_field()
    order: tuple = static_field()
    revolute: tuple = static_field()
    frame_body: tuple = static_field()

    @property
    def nbodies(self) -> int:
        """Number of moving bodies (the root and one per movable joint)."""
        return len(self.parent)

    @property
    def nq(self) -> int:
        """Configuration size: 7 for the free-flyer root plus one per joint."""
        return 7 + self.nbodies - 1

    @property
    def nv(self) -> int:
        """Velocity size: 6 for the free-flyer root plus one per joint."""
        return 6 + self.nbodies - 1

    def frame_index(self, frame: str) -> int:
        """Index of frame ``frame``; raises ``ValueError`` for an unknown name."""
        if not isinstance(frame, str) or frame not in self.frame_names:
            raise ValueError(f"unknown frame {frame!r}; frames are {', '.join(self.frame_names)}")
        return self.frame_names.index(frame)


def solo12_urdf_path() -> str:
    """Path of Solo12's URDF in the installed example-robot-data (:mod:`jaxmpc.assets`)."""
    return assets.solo12_urdf_path()


@functools.lru_cache(maxsize=8)
def _tree(path):
    return parse_urdf(path)


def build_model(urdf_path=None, dtype=None, gravity=STANDARD_GRAVITY) -> Model:
    """Build the :class:`Model` of a URDF with a free-flyer root.

    Args:
      urdf_path: URDF file; ``None`` for Solo12 (:func:`solo12_urdf_path`).
      dtype: floating dtype of the leaves (``None``: JAX's default).
      gravity: gravity magnitude [m/s^2], acting along world -z.
    Raises:
      ValueError: the file does not exist or has an unsupported tree
        (see :func:`jaxmpc.rbd.urdf.parse_urdf`).
    """
    path = solo12_urdf_path() if urdf_path is None else os.fspath(urdf_path)
    if not os.path.isfile(path):
        raise ValueError(f"URDF file {path!r} does not exist")
    tree = _tree(os.path.abspath(path))
    bodies = tree.bodies
    depth = [0] * len(bodies)
    for i, b in enumerate(bodies):
        depth[i] = 0 if b.parent < 0 else depth[b.parent] + 1
    order = sorted(range(len(bodies)), key=lambda i: (depth[i], i))
    internal = {pin: k for k, pin in enumerate(order)}
    level_sizes = tuple(int(n) for n in np.bincount(depth))

    def leaf(values):
        return jnp.asarray(np.asarray(values, dtype=np.float64), dtype=dtype)

    ob = [bodies[i] for i in order]
    return Model(
        joint_rotation=leaf([b.rotation for b in ob]),
        joint_translation=leaf([b.translation for b in ob]),
        joint_axis=leaf([b.axis for b in ob]),
        mass=leaf([b.mass for b in ob]),
        com=leaf([b.com for b in ob]),
        inertia=leaf([b.inertia for b in ob]),
        frame_rotation=leaf([f.rotation for f in tree.frames]),
        frame_translation=leaf([f.translation for f in tree.frames]),
        gravity=leaf([0.0, 0.0, -gravity]),
        body_names=tuple(b.name for b in bodies),
        joint_names=tuple(b.joint for b in bodies),
        frame_names=tuple(f.name for f in tree.frames),
        parent=tuple(-1 if b.parent < 0 else internal[b.parent] for b in ob),
        level_sizes=level_sizes,
        order=tuple(order),
        revolute=tuple(b.joint_type == "revolute" for b in ob),
        frame_body=tuple(internal[f.body] for f in tree.frames),
    )


def total_mass(model: Model):
    """Total mass of the robot [kg]."""
    return jnp.sum(model.mass)


@functools.lru_cache(maxsize=64)
def tree_matrices(parent, order):
    """Static index arrays of a tree (cached by its structure).

    Returns a dict of NumPy arrays, bodies in internal order, dofs in velocity
    order:
      ``support`` (nbodies, nv): 1 where dof k moves body b (the root's six
        dofs move every body).
      ``subtree`` (nbodies, nbodies): 1 where body j is in the subtree of i.
      ``dof_body`` (nv,): body that dof k belongs to.
      ``dof_supports`` (nv, nv): 1 where dof a is on the path to dof b.
      ``joint_dof`` (nbodies - 1,): velocity index of each non-root body's joint.
      ``joint_of_dof`` (nbodies - 1,): internal body of the joint at velocity
        index ``6 + k``.
    """
    n = len(parent)
    nv = 5 + n
    joint_dof = np.array([5 + order[b] for b in range(1, n)])
    subtree = np.zeros((n, n))
    for j in range(n):
        i = j
        while i >= 0:
            subtree[i, j] = 1.0
            i = parent[i]
    support = np.zeros((n, nv))
    support[:, :6] = 1.0
    for b in range(1, n):
        support[subtree[b] > 0, joint_dof[b - 1]] = 1.0
    dof_body = np.zeros(nv, dtype=np.int64)
    dof_body[joint_dof] = np.arange(1, n)
    return dict(
        support=support,
        subtree=subtree,
        dof_body=dof_body,
        dof_supports=support[dof_body].T.copy(),
        joint_dof=joint_dof,
        joint_of_dof=np.argsort(joint_dof) + 1,
    )
