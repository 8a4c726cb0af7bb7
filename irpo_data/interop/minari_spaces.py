"""Minari's spaces as store columns, and back.

Every space Minari stores maps to columns DuckDB can query; a Dict or Tuple (nested to any
depth) is flattened into one column per leaf, named by its path (``a/b``, ``t/0``, ``1/0/c``)::

    space                        column (one row per step)          spec (shape, dtype)
    Box (any shape, any dtype)   fixed_size_list<dtype>             shape, dtype
    Box image, JPEG-encoded      binary: the frame's JPEG bytes     [], binary
    Discrete                     int64 (a whole action: a 1-list)   [], int64
    MultiDiscrete, MultiBinary   fixed_size_list<dtype>             shape, dtype
    Text                         string                             [], string
    Dict, Tuple                  struct of the leaves' columns      fields: {path: spec}

A leaf is *encoded* where the dataset's ``jpeg_encoding`` is on and Minari takes the Box for an
image (:func:`minari.dataset.minari_storage.is_image_space`): Minari keeps those frames as JPEG
bytes, and the store keeps the same bytes, so an export gives back the same pixels. The space
itself (bounds, ``start``, charset, the nesting of Tuples) is recorded with the import, in the
manifest, from which an export rebuilds it exactly.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from irpo_data.base.errors import SchemaMismatch

LEAF_SPACES = (gym.spaces.Box, gym.spaces.Discrete, gym.spaces.MultiDiscrete,
               gym.spaces.MultiBinary, gym.spaces.Text)
"""The spaces a leaf may be; Dicts and Tuples nest them."""


def is_encoded(space: gym.Space, jpeg: bool) -> bool:
    """Whether Minari stores this leaf as JPEG bytes (its image spaces, with ``jpeg_encoding``)."""
    from minari.dataset.minari_storage import is_image_space

    return jpeg and is_image_space(space)


def leaves(space: gym.Space, what: str, parts: tuple = ()) -> list[tuple[tuple, gym.Space]]:
    """The leaves of a (nested) Dict or Tuple space, each with its path of keys and tuple
    indices, in the space's order; a space Minari has no storage for is refused."""
    if isinstance(space, LEAF_SPACES):
        return [(parts, space)]
    if isinstance(space, gym.spaces.Dict):
        return [leaf for k, sub in space.spaces.items() for leaf in leaves(sub, what, (*parts, k))]
    if isinstance(space, gym.spaces.Tuple):
        return [leaf for i, sub in enumerate(space.spaces)
                for leaf in leaves(sub, what, (*parts, i))]
    raise SchemaMismatch(
        f"{what} space {type(space).__name__} is not supported; irpo-data imports Box, "
        "Discrete, MultiDiscrete, MultiBinary and Text spaces, and Dicts and Tuples of them"
    )


def flat_key(parts: tuple) -> str:
    """``("n", "b")`` -> ``n/b``; ``("t", 0)`` -> ``t/0``: one column of a nested space."""
    return "/".join(str(p) for p in parts)


def is_nested(space: gym.Space) -> bool:
    return isinstance(space, gym.spaces.Dict | gym.spaces.Tuple)


def leaf_paths(space: gym.Space, what: str) -> dict[str, tuple]:
    """Flat key -> path of each leaf; ``{"": ()}`` for a space that is one leaf."""
    return {flat_key(parts): parts for parts, _ in leaves(space, what)}


def raw_shape(space: gym.Space, jpeg: bool) -> tuple[int, ...]:
    """The shape of one step of a leaf as Minari reads it: a Discrete, a Text and an encoded
    frame are one value per step; the other leaves have their space's shape."""
    if isinstance(space, gym.spaces.Discrete | gym.spaces.Text) or is_encoded(space, jpeg):
        return ()
    return tuple(space.shape)


def leaf_spec(space: gym.Space, jpeg: bool) -> dict[str, Any]:
    """The spec the store gives a leaf's column: its shape and dtype per step (a float Box of
    shape () is stored as one value per row, as every 1-D float column is)."""
    if isinstance(space, gym.spaces.Text):
        return {"shape": [], "dtype": "string"}
    if is_encoded(space, jpeg):
        return {"shape": [], "dtype": "binary"}
    shape = list(raw_shape(space, jpeg))
    dtype = np.dtype(space.dtype)
    if not shape and dtype.kind == "f":
        shape = [1]
    return {"shape": shape, "dtype": str(dtype)}


def space_spec(space: gym.Space, what: str, jpeg: bool) -> dict[str, Any]:
    """The spec of the columns a space maps to: one leaf's, or ``{"fields": {key: spec}}``."""
    if not is_nested(space):
        leaves(space, what)  # refuses a space with no storage
        return leaf_spec(space, jpeg)
    return {"fields": {flat_key(parts): leaf_spec(leaf, jpeg)
                       for parts, leaf in sorted(leaves(space, what),
                                                 key=lambda pl: flat_key(pl[0]))}}


def leaf_out(space: gym.Space, values: np.ndarray) -> Any:
    """One leaf's stored steps as Minari writes them: arrays of the space's shape and dtype,
    a Text's steps as a list of str."""
    if isinstance(space, gym.spaces.Text):
        return [str(v) for v in values]
    return np.asarray(values).reshape((len(values), *space.shape)).astype(space.dtype,
                                                                          copy=False)


def nest(space: gym.Space, flat: dict[str, Any], parts: tuple = ()) -> Any:
    """Flat values ({``a/b``: value}) shaped as ``space`` nests them (Dicts, Tuples)."""
    if isinstance(space, gym.spaces.Dict):
        return {k: nest(sub, flat, (*parts, k)) for k, sub in space.spaces.items()}
    if isinstance(space, gym.spaces.Tuple):
        return tuple(nest(sub, flat, (*parts, i)) for i, sub in enumerate(space.spaces))
    return flat[flat_key(parts)]


def text_of(values: Any) -> np.ndarray:
    """Strings (or the UTF-8 bytes HDF5 gives back for them) as a 1-D object array of str."""
    out = np.empty(len(values), dtype=object)
    out[:] = [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in values]
    return out


def objects(values: list) -> np.ndarray:
    """A list of Python values as a 1-D object array (never a 2-D array of their items)."""
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


def hdf5_path(parts: tuple) -> str:
    """Where Minari's hdf5 backend keeps a leaf under its group: a Tuple's item i is
    ``_index_i``."""
    return "/".join(f"_index_{p}" if isinstance(p, int) else p for p in parts)
