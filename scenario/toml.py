"""Writing a scenario document as TOML (the standard library reads TOML but does not write it).

:func:`dumps` is the inverse of ``tomllib.loads`` on scenario documents: the top-level keys,
then one ``[table]`` per table and one ``[[table]]`` per element of an array of tables,
every deeper value inline.  ``design generate`` writes its scenarios with it, and a
derived scenario (:func:`scenario.replace`) is written with it when a run needs its file.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["dumps", "value"]

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else json.dumps(k)


def value(v: Any) -> str:
    """A TOML inline value: tables, arrays, strings, booleans, numbers."""
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(str(k))} = {value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, Mapping) for x in v):
            return "[\n" + "".join(f"  {value(x)},\n" for x in v) + "]"
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)          # a JSON string is a TOML basic string
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    raise TypeError(f"no TOML form for {type(v).__name__}: {v!r}")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def dumps(doc: Mapping[str, Any], header: str = "") -> str:
    """``doc`` as TOML text; ``header``: comment lines on top."""
    out = [f"# {line}" if line else "#" for line in header.splitlines()]
    for k, v in doc.items():
        if not isinstance(v, Mapping) and not _is_table_array(v):
            out.append(f"{_key(k)} = {value(v)}")
    for k, v in doc.items():
        if isinstance(v, Mapping):
            out += ["", f"[{_key(k)}]", *(f"{_key(a)} = {value(b)}" for a, b in v.items())]
        elif _is_table_array(v):
            for item in v:
                out += ["", f"[[{_key(k)}]]",
                        *(f"{_key(a)} = {value(b)}" for a, b in item.items())]
    return "\n".join(out) + "\n"
