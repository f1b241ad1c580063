"""What every parameter Module shares: numbers stored as arrays, checks of concrete values, dotted paths.

A stage's parameters live in one `eqx.Module` with one default each (`pdrjax.pdr.StepDetection`,
`pdrjax.pdr.Eq33`, `pdrjax.magnetics.ResidualBiasFilter`, …). Its numeric fields use `number` so that
they are arrays (traced by ``eqx.filter_jit``: a new value never recompiles), and its ``__check_init__``
uses `require`, which looks only at concrete values so that traced ones (under jit, vmap, grad) pass.
A parameter is named by its dotted path in the tree (``"fusion.alpha"``), everywhere: grids, fits,
configuration and results tables.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from pdrjax._platform import is_traced

__all__ = ["default_value", "flatten", "get_path", "number", "require", "set_paths"]


def _as_array(value: ArrayLike) -> Array:
    return jnp.asarray(value)


def number(default: float):
    """A numeric Module field with this default, stored as an array."""
    return eqx.field(default=default, converter=_as_array)


def default_value(cls, name: str):
    """The declared default of field ``name`` of the Module class ``cls``, as the plain Python value it
    was written as (numbers as floats: not rounded to the array dtype the instance would hold)."""
    spec = cls.__dataclass_fields__[name]
    value = spec.default if spec.default is not dataclasses.MISSING else spec.default_factory()
    return value if isinstance(value, bool | int | str) else float(value)


def require(module: eqx.Module, name: str, condition, expected: str) -> None:
    """Raise a ValueError naming the Module, the field and its value unless ``condition(value)`` holds;
    traced values are not checked."""
    value = getattr(module, name)
    if is_traced(value):
        return
    if not bool(np.all(condition(np.asarray(value)))):
        raise ValueError(f"{type(module).__name__}: {name} must be {expected}, got {np.asarray(value)!r}")


def _fields(node) -> list[str]:
    """The public dataclass fields of a Module (not its ClassVars such as a strategy's ``name``)."""
    if not dataclasses.is_dataclass(node):
        return []
    return sorted(f.name for f in dataclasses.fields(node) if not f.name.startswith("_"))


def _plain(value: Array):
    """A scalar array as a Python number that prints as it was given (float32 0.8 as 0.8)."""
    x = np.asarray(value)
    return float(str(x)) if x.dtype == np.float32 else x.item()


def get_path(tree: eqx.Module, path: str):
    """The value at a dotted path (``"fusion.alpha"``); a clear error names the fields that exist."""
    node = tree
    for part in path.split("."):
        if not hasattr(node, part) or part not in _fields(node):
            raise ValueError(
                f"{path!r}: {type(node).__name__} has no field {part!r} (fields: {', '.join(_fields(node))})"
            )
        node = getattr(node, part)
    return node


def set_paths(tree: eqx.Module, values: Mapping[str, ArrayLike], *, dtype=None) -> eqx.Module:
    """``tree`` with the scalar parameters at the dotted paths replaced: as arrays of ``dtype`` if given,
    else arrays keep theirs and numbers take the old value's."""
    for path, value in values.items():
        old = get_path(tree, path)
        scalar = isinstance(old, float | int) or (hasattr(old, "shape") and np.shape(old) == ())
        if not scalar or isinstance(old, bool):
            raise ValueError(f"{path!r} is not a scalar parameter (it is a {type(old).__name__})")
        parts = path.split(".")

        def where(node, parts=parts):
            for part in parts:
                node = getattr(node, part)
            return node

        if dtype is not None:
            new = jnp.asarray(value, dtype)
        elif hasattr(value, "dtype"):
            new = value  # an array (or tracer) keeps its own dtype, as the caller computed it
        else:
            new = jnp.asarray(value, jnp.asarray(old).dtype)
        tree = eqx.tree_at(where, tree, new)
    return tree


def flatten(tree: eqx.Module, prefix: str) -> dict[str, object]:
    """``{prefix.path: value}`` for every scalar parameter of a Module tree, and for every strategy its
    ``name`` at its own path (``{"pdr.fusion": "eq33", "pdr.fusion.alpha": 0.8, ...}``)."""
    flat: dict[str, object] = {}
    for name in _fields(tree):
        value, path = getattr(tree, name), f"{prefix}.{name}"
        if isinstance(value, eqx.Module):
            strategy = getattr(type(value), "name", None)
            if isinstance(strategy, str):
                flat[path] = strategy
            flat.update(flatten(value, path))
        elif isinstance(value, bool | int | float | str):
            flat[path] = value
        elif hasattr(value, "shape") and np.shape(value) == ():
            flat[path] = _plain(value)
    return flat
