"""Plain JSON from calibkit's values: the one conversion every writer uses.

JSON has no NaN or infinity: they become null. numpy scalars and arrays become
numbers and lists, tuples lists, dataclasses objects of their fields; callables
(a peer's projection function) are dropped from objects.
"""

import dataclasses
import json
import math

import numpy as np


def jsonable(x):
    """x as nested dicts, lists, str, int, float (finite), bool and None."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items() if not callable(v)}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return jsonable({f.name: getattr(x, f.name) for f in dataclasses.fields(x)})
    if callable(x):
        return None
    return x


def dumps(x, **kw) -> str:
    """json.dumps of jsonable(x); never writes a bare NaN."""
    return json.dumps(jsonable(x), allow_nan=False, **kw)
