"""The experiment description: a TOML file, strict like the scenario, in the same vocabulary.

::

    format = "mas-experiment"
    version = 1
    name = "loss-vs-amplitude"
    scenario = "../deploy/scenarios/paper_a.toml"   # relative to this file
    replicates = 2                 # replicate k runs with the scenario's seed + k
    time_scale = 10.0              # both backends' (default 1): a live run at scale s and
                                   # its simulation tick every s / tick_hz scenario seconds

    unset = ["followers[*].disturbance"]   # removed: the field's default applies

    [set]                          # fixed changes, field path = value (scenario.replace)
    "runtime.duration" = 200.0
    "links[kind=obs].loss" = { model = "bernoulli", p = 0.0 }

    [[axes]]                       # the grid: every combination of the axes' values
    path = "links[kind=obs].loss.p"
    values = [0.0, 0.25, 0.5]

    [[axes]]
    path = "links[kind=obs].profile.amp"
    range = { start = 0.0, stop = 4.0, count = 5 }

    [bisect]                       # optional: per follower, the largest value that converges
    path = "links[act/{i}/{i}].profile.offset"   # {i}: the follower's id
    lo = 0.0
    hi = 4.0
    tol = 0.02

    [criterion]                    # agentd.sweep.ConvergenceCriterion
    window = 100.0
    threshold = 0.05

Every path is checked when the description is loaded: against the scenario's format and
against the base scenario (the first and the last value of each axis, and both ends of the
bisection, are applied to it), so a path that does not exist, an empty range or a value the
scenario refuses is one line naming the field (``axes[1].path: ...``), exit 2.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

import scenario
from agentd.sweep import ConvergenceCriterion
from mascore import validators as val
from mascore.errors import ConfigError
from mascore.files import read_document
from scenario import schema as S

__all__ = ["Axis", "Bisect", "Experiment", "load_experiment", "parse_experiment", "Point",
           "FORMAT", "BACKENDS"]

FORMAT = "mas-experiment"
BACKENDS = ("simulate", "live")
#: The prefix of an axis over design generate's parameters.
GEN = "generate."

_RANGE = S.Table(name="range", fields={
    "start": S.Num(doc="first value"), "stop": S.Num(doc="last value"),
    "count": S.Int(minimum=1, doc="number of values, evenly spaced")})
_AXIS = S.Table(name="[[axes]]", fields={
    "path": S.Str(doc="a scenario field path (docs/scenario.md)"),
    "values": S.Array(item=S.Node(), nonempty=True, default=None, doc="the values"),
    "range": S.Table(name="range", default=None, fields=_RANGE.fields, doc="start, stop, count"),
})
_CRIT = ConvergenceCriterion()
_CRITERION = S.Table(name="[criterion]", default={}, fields={
    "window": S.Num(rule="positive", default=_CRIT.window,
                    doc="scenario seconds at the end of each run that are judged"),
    "threshold": S.Num(rule="positive", default=_CRIT.threshold,
                       doc="largest tracking error at the end of a converged run"),
    "floor": S.Num(rule="positive", default=_CRIT.floor,
                   doc="below it the error counts as zero (the growth test is waived)"),
    "relative": S.Bool(default=_CRIT.relative,
                       doc="threshold relative to the largest error of the first half window"),
})
_BISECT = S.Table(name="[bisect]", default=None, fields={
    "path": S.Str(doc="a scenario field path with {i} for the follower's id"),
    "lo": S.Num(doc="lower end (expected to converge)"),
    "hi": S.Num(doc="upper end (expected to diverge)"),
    "tol": S.Num(rule="positive", doc="width at which the bisection stops"),
})
EXPERIMENT = S.Table(name="experiment", fields={
    "format": S.Const(value=FORMAT), "version": S.Const(value=1),
    "name": S.Str(forbidden="/*", doc="the experiment's name (output files)"),
    "scenario": S.Str(default=None, doc="the base scenario file, relative to this file"),
    "generate": S.Table(default=None, doc="instead of scenario: design generate's parameters "
                        "(followers, types, seed, degree, duration, tick_hz, publish_hz); "
                        "axes generate.<parameter> vary them, e.g. generate.followers"),
    "backend": S.Choice(values=BACKENDS, default="simulate", doc="simulate or live"),
    "replicates": S.Int(minimum=1, default=1, doc="runs per point; seeds scenario seed + k"),
    "time_scale": S.Num(rule="positive", default=1.0,
                        doc="scenario seconds per wall second of both backends (>= 1)"),
    "set": S.Table(default={}, doc="fixed changes: field path = value"),
    "unset": S.Array(item=S.Str(), default=(), doc="field paths removed (their default "
                     "applies), e.g. followers[*].disturbance"),
    "axes": S.Array(item=S.Node(), default=(), doc="the grid's axes"),
    "bisect": _BISECT,
    "criterion": _CRITERION,
})


@dataclass(frozen=True)
class Axis:
    """One axis of the grid: a field path and its values."""

    path: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Bisect:
    """Per follower, the largest value of ``path`` (``{i}``: its id) that still converges."""

    path: str
    lo: float
    hi: float
    tol: float

    @property
    def steps(self) -> int:
        """Runs after the two ends: ``ceil(log2((hi - lo) / tol))``."""
        return max(0, math.ceil(math.log2((self.hi - self.lo) / self.tol)))

    def changes(self, values: Mapping[int, float]) -> dict[str, float]:
        return {self.path.replace("{i}", str(i)): float(v) for i, v in values.items()}


@dataclass(frozen=True)
class Point:
    """One point of the grid: its index, the axes' values, and the changes they make."""

    index: int
    values: tuple[Any, ...]
    changes: Mapping[str, Any]


@dataclass(frozen=True)
class Experiment:
    """A parsed experiment description (:func:`load_experiment`)."""

    name: str
    base: Any                      # scenario.Scenario, with the [set] changes applied
    backend: str
    replicates: int
    time_scale: float
    axes: tuple[Axis, ...]
    bisect: Bisect | None
    criterion: ConvergenceCriterion
    sets: Mapping[str, Any] = field(default_factory=dict)
    source: Path | None = None
    document: Mapping[str, Any] = field(default_factory=dict, repr=False)
    generate: Mapping[str, Any] | None = None
    _bases: dict = field(default_factory=dict, repr=False, compare=False)

    def base_at(self, point: Point):
        """The point's base scenario: :attr:`base`, or the one ``design generate`` makes
        for the point's ``generate.*`` values (the ``[set]`` changes applied)."""
        gen = {k[len(GEN):]: v for k, v in point.changes.items() if k.startswith(GEN)}
        if self.generate is None or not gen:
            return self.base
        key = tuple(sorted(gen.items()))
        if key not in self._bases:
            self._bases[key] = _generated({**self.generate, **gen}, self.sets)
        return self._bases[key]

    def points(self) -> list[Point]:
        """Every combination of the axes' values (one point without axes)."""
        out = []
        for k, combo in enumerate(itertools.product(*(a.values for a in self.axes))):
            out.append(Point(k, tuple(combo), {a.path: v for a, v in zip(self.axes, combo)}))
        return out

    def scenario_at(self, point: Point, replicate: int,
                    extra: Mapping[str, Any] | None = None):
        """The scenario of one point and replicate (its seed: the base's + replicate)."""
        base = self.base_at(point)
        changes = {k: v for k, v in point.changes.items() if not k.startswith(GEN)}
        changes.update(extra or {})
        if replicate:
            changes["seed"] = int(base.seed) + int(replicate)
        return scenario.replace(base, changes) if changes else base


_GEN_KEYS = ("followers", "types", "seed", "degree", "duration", "tick_hz", "publish_hz", "name")


def _values(t: Mapping, where: str) -> tuple[Any, ...]:
    has_v, has_r = t.get("values") is not None, t.get("range") is not None
    if has_v == has_r:
        raise ConfigError(f"{where}: give either values or range")
    if has_v:
        return tuple(val.array(t["values"], f"{where}.values", nonempty=True))
    r = _RANGE.read(t["range"], f"{where}.range", ConfigError)
    if r["count"] > 1 and r["stop"] == r["start"]:
        raise ConfigError(f"{where}.range: empty (start == stop with count {r['count']})")
    return tuple(float(v) for v in np.linspace(r["start"], r["stop"], r["count"]))


def _generated(params: Mapping[str, Any], sets: Mapping[str, Any]):
    """``design generate``'s scenario for ``params``, with the ``[set]`` changes."""
    from design.generate import GenerateParams, generate

    try:
        scn = scenario.parse_scenario(generate(GenerateParams(**params)))
    except TypeError as exc:
        raise ConfigError(f"generate: {exc}") from None
    return scenario.replace(scn, dict(sets)) if sets else scn


def _check_path(base, path: str, value: Any, where: str, gen: Mapping | None = None,
                sets: Mapping | None = None) -> None:
    try:
        if path.startswith(GEN):
            if gen is None:
                raise ConfigError(f"{path}: a generate.* axis needs a [generate] table")
            key = path[len(GEN):]
            if key not in _GEN_KEYS:
                raise ConfigError(f"{path}: not a parameter of design generate (it has: "
                                  f"{', '.join(_GEN_KEYS)})")
            _generated({**gen, key: value}, sets or {})
        else:
            scenario.replace(base, path, value)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_experiment(path: str | Path) -> Experiment:
    """Load and check an experiment file; :class:`ConfigError` (one line) otherwise."""
    path = Path(path)
    return parse_experiment(read_document(path, "toml", "experiment", ConfigError),
                            base_dir=path.parent, source=path)


def parse_experiment(data: Any, base_dir: Path | None = None,
                     source: Path | None = None) -> Experiment:
    """Check an experiment given as a parsed TOML mapping (see :func:`load_experiment`)."""
    d = EXPERIMENT.read(data, "", ConfigError)
    if d["format"] != FORMAT:
        raise ConfigError(f"format: must be {FORMAT!r}, got {d['format']!r}")
    if d["version"] != 1:
        raise ConfigError(f"version: unsupported version {d['version']!r} (this reader: 1)")
    sets = dict(val.table(d["set"], "set", error=ConfigError))
    for k, path in enumerate(val.array(d["unset"], "unset", error=ConfigError)):
        sets[val.string(path, f"unset[{k}]", error=ConfigError)] = None
    gen = None
    if (d["scenario"] is None) == (d["generate"] is None):
        raise ConfigError("scenario: give either scenario (a file) or [generate]")
    if d["generate"] is not None:
        gen = dict(val.table(d["generate"], "generate", _GEN_KEYS, ("followers",),
                             error=ConfigError))
        try:
            base = _generated(gen, {})
        except ConfigError as exc:
            raise ConfigError(f"generate: {exc}") from None
    else:
        scn_path = Path(d["scenario"])
        if not scn_path.is_absolute() and base_dir is not None:
            scn_path = base_dir / scn_path
        try:
            base = scenario.load_scenario(scn_path)
        except ConfigError as exc:
            raise ConfigError(f"scenario: {exc}") from None
    if sets:
        try:
            base = scenario.replace(base, sets)
        except ConfigError as exc:
            raise ConfigError(f"set: {exc}") from None
    axes = []
    for k, a in enumerate(val.array(d["axes"], "axes", error=ConfigError)):
        w = f"axes[{k}]"
        t = _AXIS.read(a, w, ConfigError)
        ax = Axis(t["path"], _values(t, w))
        if any(ax.path == b.path for b in axes):
            raise ConfigError(f"{w}.path: {ax.path} is already an axis")
        for v in {0: ax.values[0], -1: ax.values[-1]}.values():
            _check_path(base, ax.path, v, f"{w}.path", gen, sets)
        axes.append(ax)
    bis = None
    if d["bisect"] is not None:
        b = _BISECT.read(d["bisect"], "bisect", ConfigError)
        if not b["hi"] > b["lo"]:
            raise ConfigError(f"bisect.hi: must be > lo ({b['lo']:g}), got {b['hi']:g}")
        if "{i}" not in b["path"]:
            raise ConfigError("bisect.path: must name the follower with {i}, e.g. "
                              "links[act/{i}/{i}].profile.offset")
        bis = Bisect(b["path"], b["lo"], b["hi"], b["tol"])
        for v in (bis.lo, bis.hi):
            try:
                scenario.replace(base, bis.changes({i: v for i in base.ids}))
            except ConfigError as exc:
                raise ConfigError(f"bisect.path: {exc}") from None
    if not axes and bis is None:
        raise ConfigError("axes: an experiment needs at least one axis or a [bisect]")
    if d["time_scale"] < 1.0:
        raise ConfigError(f"time_scale: must be >= 1, got {d['time_scale']}")
    c = _CRITERION.read(d["criterion"], "criterion", ConfigError)
    crit = ConvergenceCriterion(window=c["window"], threshold=c["threshold"], floor=c["floor"],
                                relative=c["relative"])
    if crit.window > base.runtime.duration:
        raise ConfigError(f"criterion.window: {crit.window:g} s is longer than the run "
                          f"({base.runtime.duration:g} s)")
    return Experiment(name=d["name"], base=base, backend=d["backend"],
                      replicates=d["replicates"], time_scale=d["time_scale"],
                      axes=tuple(axes), bisect=bis, criterion=crit, sets=sets, source=source,
                      document=dict(data), generate=gen)
