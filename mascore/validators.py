"""One validation rule per concept, shared by every reader of user input.

Scenario files, gains files, link tables, delay profiles, command-line
options and configuration records are all checked with these functions, so a
concept (a run id, a time scale, a finite number, a matrix of a given shape, a
table with known keys, ...) is accepted or refused by the same rule, with the
same message, wherever it appears.

Every rule takes the value, the *field path* that names it in the message
(``links[4].profile.omega``, ``--run-id``, ``followers[2].A``) and, as the
keyword ``error``, the exception class to raise: :class:`~mascore.errors.ConfigError`
by default, or a subclass such as ``design.exceptions.ScenarioError``.  The
message is one line, ``<field>: <what is wrong>, got <value>``, e.g.
``links[4].profile.omega: must be a finite number, got 'x'``.  A rule returns
the value converted to its canonical type (``float``, ``int``, ``ndarray``).

A range error shows the value as the float it was read as (``got 2.0``).
``bool`` is never accepted where a number is expected (TOML and JSON
distinguish them; Python does not).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

import numpy as np

from mascore.errors import ConfigError

__all__ = [
    "ErrorType", "REQUIRED", "join", "fail", "shown",
    "run_id", "time_scale", "number", "positive", "nonnegative", "probability", "integer",
    "boolean", "string", "choice", "table", "array", "matrix", "vector", "key",
    "RUN_ID_FORBIDDEN",
]

ErrorType = type[ConfigError]

#: Characters a run id may not contain: it is one chunk of every Zenoh key
#: (``mas/<run>/...``), where ``/`` separates chunks, ``*`` ``?`` ``#`` ``$``
#: are wildcard or reserved characters, and a space is never wanted.
RUN_ID_FORBIDDEN = "/*?#$ "


class _Required:
    """Marker default of :func:`key`: the key must be present."""

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


def join(where: str, name: str | int) -> str:
    """The field path of ``name`` inside ``where`` (``where.name``, ``where[3]``).

    A name that is not a plain key (a newline, a space, a dot, over 40 characters)
    is shown quoted and shortened, so that the message stays one line.
    """
    if isinstance(name, int):
        return f"{where}[{name}]"
    if not name.isprintable() or len(name) > 40 or any(c in name for c in " .[]"):
        name = shown(name, 40)
    return f"{where}.{name}" if where else name


def shown(v: Any, limit: int = 60) -> str:
    """``repr(v)`` shortened to ``limit`` characters (a message stays one short line)."""
    r = repr(v)
    return r if len(r) <= limit else r[:limit - 3] + "..."


def fail(field: str, msg: str, error: ErrorType = ConfigError) -> ConfigError:
    """The error ``<field>: <msg>`` (to be raised by the caller)."""
    return error(f"{field}: {msg}" if field else msg)


# --------------------------------------------------------------------------- scalars


def number(v: Any, field: str, *, error: ErrorType = ConfigError) -> float:
    """A finite real number (int or float, not bool), returned as float."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(v)):
        raise fail(field, f"must be a finite number, got {shown(v)}", error)
    return float(v)


def positive(v: Any, field: str, *, error: ErrorType = ConfigError) -> float:
    """A finite number ``> 0``."""
    x = number(v, field, error=error)
    if not x > 0:
        raise fail(field, f"must be > 0, got {x}", error)
    return x


def nonnegative(v: Any, field: str, *, error: ErrorType = ConfigError) -> float:
    """A finite number ``>= 0``."""
    x = number(v, field, error=error)
    if not x >= 0:
        raise fail(field, f"must be >= 0, got {x}", error)
    return x


def probability(v: Any, field: str, *, error: ErrorType = ConfigError) -> float:
    """A finite number in ``[0, 1]``."""
    x = number(v, field, error=error)
    if not 0.0 <= x <= 1.0:
        raise fail(field, f"must be a probability in [0, 1], got {x}", error)
    return x


def integer(v: Any, field: str, *, minimum: int | None = None, maximum: int | None = None,
            error: ErrorType = ConfigError) -> int:
    """An integer (not bool, not a float such as ``1.0``), optionally within bounds."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise fail(field, f"must be an integer, got {shown(v)}", error)
    v = int(v)
    if minimum is not None and v < minimum:
        raise fail(field, f"must be >= {minimum}, got {v}", error)
    if maximum is not None and v > maximum:
        raise fail(field, f"must be <= {maximum}, got {v}", error)
    return v


def boolean(v: Any, field: str, *, error: ErrorType = ConfigError) -> bool:
    """``True`` or ``False`` (not 0/1, not a string)."""
    if not isinstance(v, (bool, np.bool_)):
        raise fail(field, f"must be true or false, got {shown(v)}", error)
    return bool(v)


def string(v: Any, field: str, *, nonempty: bool = True, forbidden: str = "",
           error: ErrorType = ConfigError) -> str:
    """A string; by default non-empty; without any character of ``forbidden``."""
    if not isinstance(v, str) or (nonempty and not v) or any(c in v for c in forbidden):
        what = "a non-empty string" if nonempty else "a string"
        if forbidden:
            what += " without " + ", ".join(repr(c) for c in forbidden)
        raise fail(field, f"must be {what}, got {shown(v)}", error)
    return v


def choice(v: Any, field: str, choices: Sequence[Any], *,
           error: ErrorType = ConfigError) -> Any:
    """One of ``choices`` (compared by type and value: ``True`` is not ``1``)."""
    for c in choices:
        if type(v) is type(c) and v == c:
            return v
    raise fail(field, f"must be one of {', '.join(map(str, choices))}, got {shown(v)}", error)


def run_id(v: Any, field: str = "--run-id", *, error: ErrorType = ConfigError) -> str:
    """A run id: a non-empty key chunk (none of :data:`RUN_ID_FORBIDDEN`)."""
    if not isinstance(v, str) or not v or any(c in v for c in RUN_ID_FORBIDDEN):
        raise fail(field, "must be a non-empty key chunk (no '/', '*', '?', '#', '$' or "
                          f"space), got {shown(v)}", error)
    return v


def time_scale(v: Any, field: str = "--time-scale", *, error: ErrorType = ConfigError) -> float:
    """A time scale: scenario seconds per wall second, a finite number ``>= 1``."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(float(v)) and float(v) >= 1.0):
        raise fail(field, f"must be a number >= 1, got {shown(v)}", error)
    return float(v)


# --------------------------------------------------------------------------- containers


def table(v: Any, field: str, allowed: Collection[str] | None = None,
          required: Collection[str] = (), *, error: ErrorType = ConfigError) -> Mapping:
    """A table (mapping) with only ``allowed`` keys (any if None) and every ``required`` key.

    The first unknown key (in the table's order) is named, then the first
    missing one (in the order of ``required``).
    """
    if not isinstance(v, Mapping):
        raise fail(field, f"must be a table, got {shown(v)}", error)
    if allowed is not None:
        for k in v:
            if k not in allowed:
                raise fail(join(field, str(k)),
                           f"unknown key (allowed: {', '.join(allowed)})", error)
    for k in required:
        if k not in v:
            raise fail(join(field, k), "required", error)
    return v


def array(v: Any, field: str, *, nonempty: bool = False, what: str | None = None,
          error: ErrorType = ConfigError) -> list:
    """A list (or tuple), returned as a list.

    ``what`` describes it in the message (default ``an array`` or ``a non-empty array``).
    """
    if not isinstance(v, (list, tuple)) or (nonempty and not v):
        what = what or ("a non-empty array" if nonempty else "an array")
        raise fail(field, f"must be {what}, got {shown(v)}", error)
    return list(v)


def matrix(v: Any, field: str, rows: int | None = None, cols: int | None = None, *,
           why: str = "", square: bool = False, error: ErrorType = ConfigError) -> np.ndarray:
    """A non-empty matrix (list of equal-length rows of finite numbers) of a shape.

    Parameters
    ----------
    v : object
        The value as read (a list of lists).
    field : str
        Its field path; an entry is named ``field[r][c]``.
    rows, cols : int, optional
        The required shape (either may be None: any).
    why : str
        Appended to the expected shape in the message, e.g. ``" (the size of A)"``:
        ``expected 6 rows (the size of A), got 5`` (or ``expected 2x4, got 2x3``
        when both ``rows`` and ``cols`` are given).
    square : bool
        Require ``rows == cols``.
    """
    if not isinstance(v, (list, tuple)) or not v or not all(isinstance(r, (list, tuple)) for r in v):
        raise fail(field, f"must be a non-empty matrix (list of rows), got {shown(v)}", error)
    widths = sorted({len(r) for r in v})
    if len(widths) != 1 or widths[0] == 0:
        raise fail(field, f"rows must have one non-zero length, got lengths {widths}", error)
    for i, r in enumerate(v):
        for j, x in enumerate(r):
            number(x, f"{field}[{i}][{j}]", error=error)
    a = np.array(v, dtype=float)
    if square and a.shape[0] != a.shape[1]:
        raise fail(field, f"must be square, got {a.shape[0]}x{a.shape[1]}", error)
    r, c = a.shape
    if rows is not None and cols is not None and (r, c) != (rows, cols):
        raise fail(field, f"expected {rows}x{cols}{why}, got {r}x{c}", error)
    if rows is not None and r != rows:
        raise fail(field, f"expected {rows} rows{why}, got {r}", error)
    if cols is not None and c != cols:
        raise fail(field, f"expected {cols} columns{why}, got {c}", error)
    return a


def vector(v: Any, field: str, n: int | None = None, *, why: str = "",
           error: ErrorType = ConfigError) -> np.ndarray:
    """A non-empty list of finite numbers, of length ``n`` if given."""
    if not isinstance(v, (list, tuple)) or not v:
        raise fail(field, f"must be a non-empty list of numbers, got {shown(v)}", error)
    for k, x in enumerate(v):
        number(x, f"{field}[{k}]", error=error)
    a = np.array(v, dtype=float)
    if n is not None and a.size != n:
        raise fail(field, f"expected {n} entries{why}, got {a.size}", error)
    return a


def key(tab: Mapping, name: str, where: str, rule: Callable[..., Any], *args: Any,
        default: Any = REQUIRED, error: ErrorType = ConfigError, **kwargs: Any) -> Any:
    """``rule(tab[name], where.name, *args, **kwargs)``, or ``default`` when the key is absent.

    Without a ``default`` an absent key is refused: ``<where>.<name>: required``.
    The default is returned as is (not validated).
    """
    f = join(where, name)
    if name not in tab:
        if default is REQUIRED:
            raise fail(f, "required", error)
        return default
    return rule(tab[name], f, *args, error=error, **kwargs)
