"""Delay profiles ``tau(t)`` in scenario seconds: pure, parsed from tables, never ``eval``.

A profile is described in a scenario file by a TOML inline table whose ``kind``
selects the family (the paper's delays are all of the ``sin``/``cos`` kind)::

    { kind = "constant", value = 0.5 }
    { kind = "sin", offset = 6.0, amp = 4.0, omega = 2.0, phase = 0.0 }   # offset + amp sin(omega t + phase)
    { kind = "cos", offset = 0.5, amp = 0.1, omega = 0.5 }                 # offset + amp cos(omega t + phase)
    { kind = "sum", terms = [ { kind = "constant", value = 6.0 },
                              { kind = "sin", amp = 1.0, omega = 0.5 } ] }
    { kind = "trace", file = "delays/link_2_4.csv" }                      # CSV rows "t,tau"

``offset`` defaults to 0 and ``phase`` to 0; ``amp`` and ``omega`` are
required.  A ``sum`` adds its terms' raw values and clips the total.  A
``trace`` is interpolated piecewise-linearly and held constant before its
first and after its last row; its path is relative to the scenario's
directory.

A delay is never negative.  A profile whose formula goes below 0 is refused
(:func:`first_negative` finds where: over the scenario's duration on a 1 ms
grid, over its rows for a ``trace``) unless its table says ``clip = true``,
which clips it to 0 on purpose::

    { kind = "sin", offset = 0.5, amp = 1.0, omega = 1.0, clip = true }

``clip`` belongs to the profile's top table (not to a ``sum``'s terms, whose
raw values are added before the total is clipped).  Whatever ``clip`` says,
``tau`` is ``max(raw, 0)``; the key only records that the clipping is wanted.

Every profile offers

* ``tau(t)`` -- the delay at scenario time ``t`` (float seconds),
* ``tau_array(t)`` -- the same, vectorised over a NumPy array,
* ``bounds(horizon=None)`` -- ``(min, max)`` of ``tau`` over ``[0, horizon]``
  (over all ``t >= 0`` when ``horizon`` is None); exact for a single term, an
  enclosure (sum of the terms' ranges) for a ``sum``,
* ``to_table()`` -- the table it was parsed from (round trip with
  :func:`parse_profile`).

A profile fault (``[[faults]]`` of kind ``profile``, :mod:`scenario.faults`) makes
a link's delay piecewise in time: :func:`with_changes` builds a
:class:`Piecewise` from the link's profile and its changes (not a kind of the
scenario file: it exists only at run time, and in the certificate's check).

Length: over the project's ~400-line guide: the five profile kinds, their
parser and the negative-delay check share one table of kinds, and the
piecewise profile of profile faults is one more profile.
"""

from __future__ import annotations

import math
import pathlib
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mascore import validators as val
from mascore.errors import ConfigError
from scenario import schema as S

__all__ = [
    "Profile",
    "Constant",
    "Sinusoid",
    "Sum",
    "Trace",
    "Piecewise",
    "with_changes",
    "parse_profile",
    "first_negative",
    "negative_message",
    "PROFILE_KINDS",
    "NEGATIVE_GRID",
]

PROFILE_KINDS = tuple(S.PROFILE.variants)
#: Grid step (scenario seconds) on which :func:`first_negative` evaluates a profile.
NEGATIVE_GRID = 1e-3


# --------------------------------------------------------------------------- profiles


class Profile:
    """Base of every delay profile (scenario seconds in, scenario seconds out)."""

    kind: str = ""
    #: ``clip = true`` in the table: the profile may go below 0 and is clipped on purpose.
    clip: bool = False

    def raw(self, t: float) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def raw_array(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def raw_bounds(self, horizon: float | None) -> tuple[float, float]:  # pragma: no cover
        raise NotImplementedError

    def tau(self, t: float) -> float:
        """Delay (scenario seconds) of a message sent at scenario time ``t``."""
        v = self.raw(t)
        return v if v > 0.0 else 0.0

    def compile(self):
        """A fast ``float -> float`` equivalent of :meth:`tau` (the scheduler's hot path)."""
        return self.tau

    def tau_array(self, t: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`tau`."""
        return np.maximum(self.raw_array(np.asarray(t, dtype=float)), 0.0)

    def bounds(self, horizon: float | None = None) -> tuple[float, float]:
        """``(min, max)`` of ``tau`` over ``[0, horizon]`` (all ``t >= 0`` if None)."""
        if horizon is not None and not (horizon >= 0.0):
            raise ValueError(f"horizon must be >= 0, got {horizon}")
        lo, hi = self.raw_bounds(horizon)
        return max(lo, 0.0), max(hi, 0.0)

    def to_table(self) -> dict:  # pragma: no cover - overridden
        raise NotImplementedError

    def describe(self) -> str:
        """A short human-readable formula, e.g. ``6 + 4 sin(2 t)``."""
        return self.kind


@dataclass(frozen=True)
class Constant(Profile):
    """``tau(t) = value``."""

    value: float
    kind: str = field(default="constant", init=False)
    clip: bool = field(default=False, kw_only=True)

    def raw(self, t: float) -> float:
        return self.value

    def raw_array(self, t: np.ndarray) -> np.ndarray:
        return np.full(np.shape(t), self.value, dtype=float)

    def compile(self):
        v = self.value if self.value > 0.0 else 0.0
        return lambda t: v

    def raw_bounds(self, horizon: float | None) -> tuple[float, float]:
        return self.value, self.value

    def to_table(self) -> dict:
        return _clip_key(self, {"kind": "constant", "value": self.value})

    def describe(self) -> str:
        return f"{self.value:g}"


@dataclass(frozen=True)
class Sinusoid(Profile):
    """``offset + amp * f(omega t + phase)`` with ``f`` = sin (``kind="sin"``) or cos."""

    offset: float
    amp: float
    omega: float
    phase: float = 0.0
    kind: str = "sin"
    clip: bool = field(default=False, kw_only=True)

    def __post_init__(self) -> None:
        if self.kind not in ("sin", "cos"):
            raise ValueError(f"Sinusoid kind must be sin or cos, got {self.kind!r}")

    @property
    def _phase_sin(self) -> float:
        # cos(x) = sin(x + pi/2): one code path for both.
        return self.phase + (math.pi / 2 if self.kind == "cos" else 0.0)

    def raw(self, t: float) -> float:
        return self.offset + self.amp * math.sin(self.omega * t + self._phase_sin)

    def raw_array(self, t: np.ndarray) -> np.ndarray:
        return self.offset + self.amp * np.sin(self.omega * t + self._phase_sin)

    def compile(self):
        off, amp, w, ph, sin = self.offset, self.amp, self.omega, self._phase_sin, math.sin

        def tau(t: float) -> float:
            v = off + amp * sin(w * t + ph)
            return v if v > 0.0 else 0.0

        return tau

    def raw_bounds(self, horizon: float | None) -> tuple[float, float]:
        a = abs(self.amp)
        w = abs(self.omega)
        if a == 0.0 or w == 0.0:
            v = self.raw(0.0)
            return v, v
        if horizon is None or w * horizon >= 2 * math.pi:
            return self.offset - a, self.offset + a
        # Exact on [0, horizon]: the end points and every critical point inside.
        vals = [self.raw(0.0), self.raw(horizon)]
        ph = self._phase_sin
        # Critical points: omega t + ph = pi/2 + k pi.
        lo_arg, hi_arg = sorted((ph, self.omega * horizon + ph))
        k = math.ceil((lo_arg - math.pi / 2) / math.pi)
        while math.pi / 2 + k * math.pi <= hi_arg:
            vals.append(self.offset + self.amp * math.sin(math.pi / 2 + k * math.pi))
            k += 1
        return min(vals), max(vals)

    def to_table(self) -> dict:
        d = {"kind": self.kind, "offset": self.offset, "amp": self.amp, "omega": self.omega}
        if self.phase != 0.0:
            d["phase"] = self.phase
        return _clip_key(self, d)

    def describe(self) -> str:
        arg = f"{self.omega:g} t" + (f" + {self.phase:g}" if self.phase else "")
        return f"{self.offset:g} + {self.amp:g} {self.kind}({arg})"


@dataclass(frozen=True)
class Sum(Profile):
    """``sum of the terms' raw values``, clipped at 0 as a whole."""

    terms: tuple[Profile, ...]
    kind: str = field(default="sum", init=False)
    clip: bool = field(default=False, kw_only=True)

    def raw(self, t: float) -> float:
        s = 0.0
        for term in self.terms:
            s += term.raw(t)
        return s

    def raw_array(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros(np.shape(t), dtype=float)
        for term in self.terms:
            out = out + term.raw_array(t)
        return out

    def raw_bounds(self, horizon: float | None) -> tuple[float, float]:
        lo = hi = 0.0
        for term in self.terms:
            a, b = term.raw_bounds(horizon)
            lo += a
            hi += b
        return lo, hi

    def to_table(self) -> dict:
        return _clip_key(self, {"kind": "sum", "terms": [t.to_table() for t in self.terms]})

    def describe(self) -> str:
        return " + ".join(f"({t.describe()})" for t in self.terms)


@dataclass(frozen=True)
class Trace(Profile):
    """Piecewise-linear interpolation of ``(t, tau)`` rows, held constant outside.

    ``file`` is the path as written in the scenario (kept for :meth:`to_table`);
    ``path`` is where it was read from.
    """

    file: str
    times: tuple[float, ...]
    values: tuple[float, ...]
    path: pathlib.Path | None = field(default=None, compare=False)
    kind: str = field(default="trace", init=False)
    clip: bool = field(default=False, kw_only=True)

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or not self.times:
            raise ValueError("trace needs as many times as values, at least one row")
        object.__setattr__(self, "_t", np.asarray(self.times, dtype=float))
        object.__setattr__(self, "_v", np.asarray(self.values, dtype=float))

    def raw(self, t: float) -> float:
        ts = self.times
        if t <= ts[0]:
            return self.values[0]
        if t >= ts[-1]:
            return self.values[-1]
        import bisect

        i = bisect.bisect_right(ts, t)  # ts[i-1] <= t < ts[i]
        t0, t1 = ts[i - 1], ts[i]
        v0, v1 = self.values[i - 1], self.values[i]
        return v0 + (v1 - v0) * (t - t0) / (t1 - t0)

    def raw_array(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self._t, self._v)  # type: ignore[attr-defined]

    def raw_bounds(self, horizon: float | None) -> tuple[float, float]:
        if horizon is None:
            return min(self.values), max(self.values)
        pts = [self.raw(0.0), self.raw(horizon)]
        pts += [v for t, v in zip(self.times, self.values) if 0.0 <= t <= horizon]
        return min(pts), max(pts)

    def to_table(self) -> dict:
        return _clip_key(self, {"kind": "trace", "file": self.file})

    def describe(self) -> str:
        return f"trace({self.file}, {len(self.times)} rows)"


@dataclass(frozen=True)
class Piecewise(Profile):
    """``first`` before ``starts[0]``, then ``pieces[k]`` from ``starts[k]`` on.

    Built by :func:`with_changes` from a link's profile and its profile
    faults: each piece is evaluated at the same time ``t`` as the whole
    (send time on a ``network`` link, release instant on a ``paper`` one).
    """

    first: Profile
    starts: tuple[float, ...]
    pieces: tuple[Profile, ...]
    kind: str = field(default="piecewise", init=False)
    clip: bool = field(default=False, kw_only=True)

    def __post_init__(self) -> None:
        if len(self.starts) != len(self.pieces) or not self.starts:
            raise ValueError("piecewise needs as many starts as pieces, at least one")
        if any(b < a for a, b in zip(self.starts, self.starts[1:])):
            raise ValueError(f"piecewise starts must not decrease, got {self.starts}")

    def _at(self, t: float) -> Profile:
        k = bisect_right(self.starts, t)
        return self.pieces[k - 1] if k else self.first

    def raw(self, t: float) -> float:
        return self._at(t).raw(t)

    def tau(self, t: float) -> float:
        return self._at(t).tau(t)

    def compile(self):
        starts, fns = self.starts, (self.first.compile(),) + tuple(p.compile()
                                                                     for p in self.pieces)
        if len(starts) == 1:
            s0, f0, f1 = starts[0], fns[0], fns[1]
            return lambda t: f1(t) if t >= s0 else f0(t)
        return lambda t: fns[bisect_right(starts, t)](t)

    def tau_array(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        k = np.searchsorted(np.asarray(self.starts), t, side="right")
        out = self.first.tau_array(t)
        for i, p in enumerate(self.pieces):
            m = k == i + 1
            if m.any():
                out[m] = p.tau_array(t[m])
        return out

    def raw_array(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        k = np.searchsorted(np.asarray(self.starts), t, side="right")
        out = np.asarray(self.first.raw_array(t), dtype=float)
        for i, p in enumerate(self.pieces):
            m = k == i + 1
            if m.any():
                out[m] = p.raw_array(t[m])
        return out

    def raw_bounds(self, horizon: float | None) -> tuple[float, float]:
        """An enclosure: each piece's range up to where the next begins (or the horizon)."""
        ends = self.starts + (math.inf,)
        spans = [(self.first, 0.0, ends[0])] + [
            (p, a, b) for p, a, b in zip(self.pieces, self.starts, ends[1:])]
        lo, hi = math.inf, -math.inf
        for p, a, b in spans:
            if horizon is not None and a > horizon:
                continue
            end = b if horizon is None else min(b, horizon)
            x, y = p.raw_bounds(None if math.isinf(end) else max(end, 0.0))
            lo, hi = min(lo, x), max(hi, y)
        return lo, hi

    def to_table(self) -> dict:
        """Not a scenario kind: the first profile and the changes, for display."""
        return {"kind": "piecewise", "first": self.first.to_table(),
                "changes": [{"at": a, "profile": p.to_table()}
                            for a, p in zip(self.starts, self.pieces)]}

    def describe(self) -> str:
        return f"({self.first.describe()})" + "".join(
            f", from {a:g}: ({p.describe()})" for a, p in zip(self.starts, self.pieces))


def with_changes(profile: Profile, changes) -> Profile:
    """``profile`` changed at the given ``(at, profile)`` instants (time order kept).

    Returns ``profile`` itself when there are no changes, a :class:`Piecewise`
    otherwise (``scenario.faults.profile_changes`` gives a link's changes).
    """
    ch = sorted(changes, key=lambda c: c[0])
    if not ch:
        return profile
    return Piecewise(profile, tuple(float(a) for a, _ in ch), tuple(p for _, p in ch))


# --------------------------------------------------------------------------- parsing


def _read_trace(path: pathlib.Path, where: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{where}.file: cannot read {str(path)!r}: {exc.strerror}") from None
    times: list[float] = []
    values: list[float] = []
    header_seen = False
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        if len(parts) != 2:
            raise ConfigError(
                f"{where}.file: {path.name} line {lineno}: expected 't,tau', got {s[:40]!r}")
        try:
            t, v = float(parts[0]), float(parts[1])
        except ValueError:
            if not times and not header_seen:
                header_seen = True  # one header row such as "t,tau"
                continue
            raise ConfigError(
                f"{where}.file: {path.name} line {lineno}: not numbers: {s[:40]!r}") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise ConfigError(f"{where}.file: {path.name} line {lineno}: non-finite value")
        if times and not t > times[-1]:
            raise ConfigError(
                f"{where}.file: {path.name} line {lineno}: times must increase strictly")
        times.append(t)
        values.append(v)
    if not times:
        raise ConfigError(f"{where}.file: {path.name} holds no 't,tau' rows")
    return tuple(times), tuple(values)


def _clip_key(p: Profile, d: dict) -> dict:
    if p.clip:
        d["clip"] = True
    return d


def first_negative(profile: Profile, horizon: float | None,
                   step: float = NEGATIVE_GRID) -> tuple[float, float, float] | None:
    """Where the profile's formula first goes below 0, or None if it never does.

    Parameters
    ----------
    profile : Profile
    horizon : float or None
        Scenario duration: the formula is evaluated on ``[0, horizon]`` on a
        grid of ``step`` (plus a trace's rows in that interval).  A
        :class:`Trace` is checked over all its rows whatever the horizon (its
        values between rows are their linear interpolation); other profiles
        are not checked when ``horizon`` is None.
    step : float
        Grid step, scenario seconds.

    Returns
    -------
    tuple of float or None
        ``(t_first, t_min, v_min)``: the first grid time where the value is
        negative, and the time and value of the minimum of that first negative
        stretch.
    """
    if profile.raw_bounds(None if isinstance(profile, Trace) else horizon)[0] >= 0.0:
        return None         # its lower bound (exact, or an enclosure for a sum) is >= 0
    if isinstance(profile, Trace):
        t = np.asarray(profile.times, dtype=float)
    elif horizon is None:
        return None
    else:
        n = int(math.ceil(horizon / step))
        t = np.minimum(np.arange(n + 1, dtype=float) * step, horizon)
    v = profile.raw_array(t)
    neg = v < 0.0
    if not neg.any():
        return None
    k0 = int(np.argmax(neg))
    back = np.nonzero(~neg[k0:])[0]
    k1 = k0 + int(back[0]) if back.size else len(v)
    km = k0 + int(np.argmin(v[k0:k1]))
    return float(t[k0]), float(t[km]), float(v[km])


def negative_message(found: tuple[float, float, float]) -> str:
    """The refusal's text (after the field name) for a :func:`first_negative` result."""
    t0, tm, vm = found
    start = f"from t = {t0:.3f} s, " if t0 != tm else ""
    return (f"goes negative ({start}{vm:.3f} s at t = {tm:.3f} s); set clip = true to clip "
            "it to 0 on purpose")


def parse_profile(table: Any, *, base_dir: pathlib.Path | None = None,
                  where: str = "profile", horizon: float | None = None) -> Profile:
    """Build a :class:`Profile` from its table; raise :class:`ConfigError` naming the field.

    Parameters
    ----------
    table : mapping
        The profile table (see the module docstring for the kinds).
    base_dir : pathlib.Path, optional
        Directory that a trace's relative ``file`` is resolved against
        (the scenario's directory); the working directory when None.
    where : str
        Field path used in error messages, e.g. ``links[4].profile``.
    horizon : float, optional
        The scenario's duration: a profile without ``clip = true`` that goes
        negative on ``[0, horizon]`` is refused (see :func:`first_negative`;
        a trace's rows are always checked).
    """
    p = _parse(table, base_dir, where, top=True)
    if not p.clip:
        found = first_negative(p, horizon)
        if found is not None:
            raise ConfigError(f"{where}: {negative_message(found)}")
    return p


def _parse(table: Any, base_dir: pathlib.Path | None, where: str, top: bool) -> Profile:
    union = S.PROFILE if top else S.PROFILE_TERM
    kind, keys = union.variant(table, where, ConfigError)
    if not top and "clip" in table:
        raise ConfigError(f"{where}.clip: only allowed on the profile's top table (a sum "
                          "clips its total)")
    t = keys.read(table, where, ConfigError)
    clip = t.get("clip", False)
    if kind == "constant":
        return Constant(t["value"], clip=clip)
    if kind in ("sin", "cos"):
        return Sinusoid(offset=t["offset"], amp=t["amp"], omega=t["omega"], phase=t["phase"],
                        kind=kind, clip=clip)
    if kind == "sum":
        terms = val.array(t["terms"], f"{where}.terms", nonempty=True,
                          what="a non-empty list of profile tables")
        return Sum(tuple(_parse(term, base_dir, f"{where}.terms[{i}]", top=False)
                         for i, term in enumerate(terms)), clip=clip)
    # trace
    f = t["file"]
    p = pathlib.Path(f)
    if not p.is_absolute():
        p = (base_dir if base_dir is not None else pathlib.Path.cwd()) / p
    times, values = _read_trace(p, where)
    return Trace(file=f, times=times, values=values, path=p, clip=clip)
