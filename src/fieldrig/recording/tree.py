"""A nested dict in HDF5 and back: how a simulated shot's ground truth is stored.

dict -> group; numpy array -> dataset; str, int, float, bool (and numpy scalars) ->
attribute of the group; anything else JSON can hold (lists, None, tuples) -> one
entry of the group's ``__json__`` attribute. Reading gives back the same keys with
the same values (arrays as arrays, tuples as lists).
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from fieldrig.recording.layout import RecordingError

JSON_ATTR = "__json__"
_SCALARS = (str, bool, int, float, np.generic)


def write_tree(group: h5py.Group, tree: dict[str, Any], where: str = "truth") -> None:
    """Write ``tree`` under ``group``; ``where`` names the path in errors."""
    as_json: dict[str, Any] = {}
    for key, value in tree.items():
        if not isinstance(key, str) or not key or "/" in key or key == JSON_ATTR:
            raise RecordingError(f"{where}: key {key!r} cannot name an HDF5 object")
        if isinstance(value, dict):
            write_tree(group.create_group(key), value, f"{where}/{key}")
        elif isinstance(value, np.ndarray):
            if value.dtype.hasobject:
                raise RecordingError(f"{where}/{key}: object arrays cannot be stored")
            group.create_dataset(key, data=value)
        elif isinstance(value, _SCALARS):
            group.attrs[key] = value
        else:
            as_json[key] = value
    if as_json:
        try:
            group.attrs[JSON_ATTR] = json.dumps(as_json)
        except TypeError as error:
            raise RecordingError(f"{where}: {error}") from None


def read_tree(group: h5py.Group) -> dict[str, Any]:
    """The dict :func:`write_tree` stored under ``group``."""
    tree: dict[str, Any] = {}
    for key, value in group.attrs.items():
        if key == JSON_ATTR:
            tree.update(json.loads(value))
        elif isinstance(value, bytes):
            tree[key] = value.decode()
        elif isinstance(value, np.generic):
            tree[key] = value.item()
        else:
            tree[key] = value
    for key, item in group.items():
        tree[key] = read_tree(item) if isinstance(item, h5py.Group) else item[()]
    return tree
