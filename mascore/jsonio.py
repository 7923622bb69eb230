"""One rule for turning the project's values into strict JSON, and back for floats.

Every JSON document the project writes (gains files, run summaries,
comparisons, reproduction records, ``--json`` outputs) goes through
:func:`to_json`, so a value is written the same way wherever it appears:

=====================================  =====================================
Python value                           JSON value
=====================================  =====================================
finite ``float`` / NumPy floating      number
NaN                                    ``null`` (no value)
``+inf`` / ``-inf``                    the strings ``"inf"`` / ``"-inf"``
``int`` / NumPy integer                number
``bool`` / ``numpy.bool_``             ``true`` / ``false``
``None``, ``str``                      unchanged
NumPy array, ``list``, ``tuple``       array (element by element)
mapping                                object (keys converted with ``str``)
dataclass instance                     object of its fields
anything else                          ``str(value)``
=====================================  =====================================

Infinity is kept (as a string) because it carries meaning in this project: a
closed loop stable for every constant delay has an infinite margin, a relative
difference against zero is infinite.  NaN means "no number" and becomes
``null``.  The last row keeps a document writable whatever foreign data (e.g.
counters decoded from the network) it carries.

:func:`float_of` reads such a number back: a number, ``null`` (NaN) or one of
the strings ``"inf"``, ``"-inf"`` and ``"nan"`` (which older gains files hold).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from mascore.errors import ConfigError

__all__ = ["to_json", "dumps", "float_of", "NONFINITE_STRINGS"]

#: The strings :func:`float_of` accepts for non-finite floats.
NONFINITE_STRINGS = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def to_json(v: Any) -> Any:
    """``v`` as a value that ``json.dumps(..., allow_nan=False)`` accepts (see the table above).

    Parameters
    ----------
    v : object

    Returns
    -------
    object
        Built from ``dict``, ``list``, ``str``, ``int``, ``float``, ``bool`` and ``None``.
    """
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if math.isfinite(x):
            return x
        if math.isnan(x):
            return None
        return "inf" if x > 0 else "-inf"
    if isinstance(v, np.ndarray):
        return to_json(v.tolist())
    if isinstance(v, Mapping):
        return {str(k): to_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [to_json(x) for x in v]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: to_json(getattr(v, f.name)) for f in dataclasses.fields(v)}
    return str(v)


def dumps(v: Any, **kwargs: Any) -> str:
    """``json.dumps(to_json(v), allow_nan=False, **kwargs)``."""
    return json.dumps(to_json(v), allow_nan=False, **kwargs)


def float_of(v: Any, field: str = "", *, error: type[ConfigError] = ConfigError) -> float:
    """The float a JSON value written by :func:`to_json` stands for.

    ``null`` is NaN; ``"inf"``, ``"-inf"`` and ``"nan"`` are the non-finite floats.

    Raises
    ------
    ConfigError (or ``error``)
        For any other value, naming ``field``.
    """
    if v is None:
        return math.nan
    if isinstance(v, str) and v in NONFINITE_STRINGS:
        return NONFINITE_STRINGS[v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    raise error(f"{field}: must be a number, null, 'inf', '-inf' or 'nan', got {v!r}"[:200])
