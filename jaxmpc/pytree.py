"""Frozen dataclasses that are JAX pytrees.

Fields are leaves unless declared with :func:`static_field`, which makes them
part of the tree structure (hashable, compared by value, never traced). Sizes
and flags are static; gains and physical quantities are leaves, so they can be
``vmap``-ed and differentiated.
"""

import dataclasses

import jax

__all__ = ["pytree_dataclass", "static_field"]


def static_field(default=dataclasses.MISSING, **kwargs):
    """A dataclass field that belongs to the tree structure, not its leaves."""
    metadata = dict(kwargs.pop("metadata", {}), static=True)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass registered as a pytree.

    ``replace`` is added as a method, as in ``flax.struct``.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    cls.replace = lambda self, **changes: dataclasses.replace(self, **changes)
    return cls
