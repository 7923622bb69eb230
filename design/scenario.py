"""The scenario file: strict loading into frozen dataclasses.

A scenario (TOML, ``format = "mas-scenario"``, ``version = 1``) holds the
leader (A0, C0, x0), the followers (A_i, B_i, C_i, x0, disturbance) or, in
``mode = "homogeneous"``, one shared ``[plant]`` (A, B), the graph, a delay
profile for every communication link and every follower's input link
(parsed by :func:`netem.links.parse_links`), and the design, observer and
runtime parameters.  ``deploy/scenarios/paper_a.toml`` is the annotated
example.

Every problem is refused with a :class:`design.exceptions.ScenarioError`
whose one-line message starts with the offending field, e.g.
``followers[2].B: expected 6 rows (the size of A), got 5``.  Refused: unknown
keys, missing keys, wrong dimensions, non-finite numbers, duplicate ids, edges
to unknown agents, a graph with no spanning tree rooted at the leader, a
graph edge or follower without a delay profile, a link that is not in the
graph.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from design.exceptions import ScenarioError
from mascore.errors import ConfigError
from mascore.files import read_document

FORMAT = "mas-scenario"
VERSION = 1
MODES = ("heterogeneous", "homogeneous")


# --------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class Disturbance:
    """``v(t) = sum_k vectors[k] * sin(omegas[k] t + phases[k])`` on [start, stop)."""

    start: float
    stop: float
    vectors: np.ndarray  # (k, n)
    omegas: np.ndarray  # (k,)
    phases: np.ndarray  # (k,)

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop

    def value(self, t: float) -> np.ndarray:
        if not self.active(t):
            return np.zeros(self.vectors.shape[1])
        return self.vectors.T @ np.sin(self.omegas * t + self.phases)

    def amplitude_bound(self) -> float:
        """An upper bound of ``||v(t)||`` (the paper's Delta_i)."""
        return float(np.sum(np.linalg.norm(self.vectors, axis=1)))


@dataclass(frozen=True)
class Leader:
    A: np.ndarray
    C: np.ndarray
    x0: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def q(self) -> int:
        return self.C.shape[0]


@dataclass(frozen=True)
class Follower:
    id: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    disturbance: Disturbance | None = None

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.B.shape[1]

    @property
    def q(self) -> int:
        return self.C.shape[0]

    @property
    def plant_key(self) -> str:
        """Equal for followers with identical (A, B): their LMIs are solved once."""
        return _digest({"A": self.A, "B": self.B})[:16]


@dataclass(frozen=True)
class Edge:
    src: int
    dst: int
    weight: float = 1.0


@dataclass(frozen=True)
class DesignParams:
    algorithm: int = 1
    tau_bar: float = 0.9
    tau_hat: float = 0.8
    delta: float = 0.1
    varepsilon: float = 0.3
    chi: float | None = None
    solver: str = "CLARABEL"
    least_squares: bool = False


@dataclass(frozen=True)
class ObserverParams:
    epsilon: float = 0.3


@dataclass(frozen=True)
class RuntimeParams:
    duration: float = 400.0
    tick_hz: float = 200.0
    publish_hz: float = 100.0
    phases: tuple[float, ...] = (0.0, 400.0)


@dataclass(frozen=True)
class Scenario:
    name: str
    mode: str
    seed: int
    leader: Leader
    followers: tuple[Follower, ...]
    edges: tuple[Edge, ...]
    links: tuple[Any, ...]  # netem.links.LinkSpec
    design: DesignParams = field(default_factory=DesignParams)
    observer: ObserverParams = field(default_factory=ObserverParams)
    runtime: RuntimeParams = field(default_factory=RuntimeParams)
    source: Path | None = None

    # -- lookup ------------------------------------------------------------
    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(f.id for f in self.followers)

    @property
    def N(self) -> int:
        return len(self.followers)

    def follower(self, i: int) -> Follower:
        for f in self.followers:
            if f.id == i:
                return f
        raise KeyError(f"agent {i} is not a follower of scenario {self.name!r}")

    def in_neighbors(self, i: int) -> tuple[tuple[int, float], ...]:
        return tuple((e.src, e.weight) for e in self.edges if e.dst == i)

    def link(self, kind: str, src: int, dst: int):
        for lk in self.links:
            if lk.kind == kind and lk.src == src and lk.dst == dst:
                return lk
        raise KeyError(f"no {kind} link {src}->{dst} in scenario {self.name!r}")

    # -- graph matrices ----------------------------------------------------
    def _index(self) -> dict[int, int]:
        idx = {0: 0}
        idx.update({fid: k + 1 for k, fid in enumerate(self.ids)})
        return idx

    def adjacency(self) -> np.ndarray:
        """(N+1)x(N+1), ``a[i, j]`` = weight of edge j -> i; index 0 is the leader."""
        idx = self._index()
        a = np.zeros((self.N + 1, self.N + 1))
        for e in self.edges:
            a[idx[e.dst], idx[e.src]] += e.weight
        return a

    def laplacian(self) -> np.ndarray:
        a = self.adjacency()
        return np.diag(a.sum(axis=1)) - a

    def L1(self) -> np.ndarray:
        return self.laplacian()[1:, 1:]

    def L2(self) -> np.ndarray:
        return self.laplacian()[1:, :1]

    # -- identity ----------------------------------------------------------
    @property
    def hash(self) -> str:
        """sha256 of the design-relevant content (what a gains file depends on)."""
        return _digest(self._design_content())

    def _design_content(self) -> dict:
        return {
            "mode": self.mode,
            "leader": {"A": self.leader.A, "C": self.leader.C},
            "followers": [
                {"id": f.id, "A": f.A, "B": f.B, "C": f.C} for f in self.followers
            ],
            "edges": [[e.src, e.dst, e.weight] for e in self.edges],
            "design": dataclasses.asdict(self.design),
            "observer": dataclasses.asdict(self.observer),
        }

    def replace(self, **changes) -> "Scenario":
        return dataclasses.replace(self, **changes)

    def with_design(self, **changes) -> "Scenario":
        return dataclasses.replace(self, design=dataclasses.replace(self.design, **changes))


def _canon(obj):
    if isinstance(obj, np.ndarray):
        return [_canon(v) for v in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _canon(v) for k, v in sorted(obj.items())}
    if isinstance(obj, float):
        return float(repr(obj)) if math.isfinite(obj) else repr(obj)
    return obj


def _digest(obj) -> str:
    text = json.dumps(_canon(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------
# Strict parsing helpers


def _err(where: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{where}: {msg}")


def _table(d: Any, where: str, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise _err(where, f"expected a table, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise _err(f"{where}.{unknown[0]}" if where else unknown[0],
                   f"unknown key (allowed: {', '.join(sorted(allowed))})")
    missing = sorted(required - set(d))
    if missing:
        raise _err(f"{where}.{missing[0]}" if where else missing[0], "missing")
    return d


def _num(v: Any, where: str, *, positive=False, nonneg=False, integer=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(where, f"must be a number, got {v!r}")
    if integer and not isinstance(v, int):
        raise _err(where, f"must be an integer, got {v!r}")
    if not math.isfinite(v):
        raise _err(where, f"must be finite, got {v!r}")
    if positive and not v > 0:
        raise _err(where, f"must be > 0, got {v!r}")
    if nonneg and not v >= 0:
        raise _err(where, f"must be >= 0, got {v!r}")
    return v


def _matrix(v: Any, where: str, rows: int | None = None, cols: int | None = None,
            what_rows: str = "", what_cols: str = "") -> np.ndarray:
    if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
        raise _err(where, "must be a non-empty list of rows (a matrix)")
    widths = {len(r) for r in v}
    if len(widths) != 1 or 0 in widths:
        raise _err(where, f"rows have different or zero lengths {sorted(widths)}")
    for r_i, r in enumerate(v):
        for c_i, x in enumerate(r):
            _num(x, f"{where}[{r_i}][{c_i}]")
    m = np.array(v, dtype=float)
    if rows is not None and m.shape[0] != rows:
        raise _err(where, f"expected {rows} rows{what_rows}, got {m.shape[0]}")
    if cols is not None and m.shape[1] != cols:
        raise _err(where, f"expected {cols} columns{what_cols}, got {m.shape[1]}")
    return m


def _vector(v: Any, where: str, n: int | None = None, what: str = "") -> np.ndarray:
    if not isinstance(v, list) or not v:
        raise _err(where, "must be a non-empty list of numbers")
    for k, x in enumerate(v):
        _num(x, f"{where}[{k}]")
    a = np.array(v, dtype=float)
    if n is not None and a.size != n:
        raise _err(where, f"expected {n} entries{what}, got {a.size}")
    return a


def _square(v: Any, where: str) -> np.ndarray:
    m = _matrix(v, where)
    if m.shape[0] != m.shape[1]:
        raise _err(where, f"must be square, got {m.shape[0]}x{m.shape[1]}")
    return m


def _disturbance(d: Any, where: str, n: int) -> Disturbance:
    d = _table(d, where, {"start", "stop", "terms"}, {"terms"})
    start = _num(d.get("start", 0.0), f"{where}.start", nonneg=True)
    stop = _num(d["stop"], f"{where}.stop") if "stop" in d else math.inf
    if stop <= start:
        raise _err(f"{where}.stop", f"must be > start ({start}), got {stop}")
    terms = d["terms"]
    if not isinstance(terms, list) or not terms:
        raise _err(f"{where}.terms", "must be a non-empty list of tables")
    vecs, oms, phs = [], [], []
    for k, t in enumerate(terms):
        w = f"{where}.terms[{k}]"
        t = _table(t, w, {"vector", "omega", "phase"}, {"vector", "omega"})
        vecs.append(_vector(t["vector"], f"{w}.vector", n, " (the follower's state size)"))
        oms.append(_num(t["omega"], f"{w}.omega", nonneg=True))
        phs.append(_num(t.get("phase", 0.0), f"{w}.phase"))
    return Disturbance(start, stop, np.array(vecs), np.array(oms), np.array(phs))


def spanning_tree_unreached(n_followers_ids: tuple[int, ...], edges: tuple[Edge, ...]) -> list[int]:
    """Followers not reachable from the leader (0) along the edges (empty: tree exists)."""
    out: dict[int, list[int]] = {}
    for e in edges:
        if e.weight > 0:
            out.setdefault(e.src, []).append(e.dst)
    seen, stack = {0}, [0]
    while stack:
        for j in out.get(stack.pop(), []):
            if j not in seen:
                seen.add(j)
                stack.append(j)
    return [i for i in n_followers_ids if i not in seen]


# --------------------------------------------------------------------------
# Loading

_TOP = {"format", "version", "name", "mode", "seed", "leader", "plant", "followers",
        "graph", "links", "design", "observer", "runtime"}


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        With a one-line message naming the field (exit code 2).
    """
    path = Path(path)
    data = read_document(path, "toml", "scenario", ScenarioError)
    return parse_scenario(data, base_dir=path.parent, source=path)


def parse_scenario(data: Mapping, base_dir: Path | None = None,
                   source: Path | None = None) -> Scenario:
    """Validate a scenario given as a parsed TOML mapping (see :func:`load_scenario`)."""
    d = _table(dict(data), "", _TOP, {"format", "version", "name", "leader", "followers",
                                       "graph", "links"})
    if d["format"] != FORMAT:
        raise _err("format", f"must be {FORMAT!r}, got {d['format']!r}")
    if d["version"] != VERSION:
        raise _err("version", f"unsupported version {d['version']!r} (this reader: {VERSION})")
    name = d["name"]
    if not isinstance(name, str) or not name or "/" in name or "*" in name:
        raise _err("name", "must be a non-empty string without '/' or '*'")
    mode = d.get("mode", "heterogeneous")
    if mode not in MODES:
        raise _err("mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    seed = int(_num(d.get("seed", 0), "seed", integer=True, nonneg=True))

    # -- leader and plants -------------------------------------------------
    if mode == "homogeneous":
        if "plant" not in d:
            raise _err("plant", "missing (a homogeneous scenario has one [plant] A, B)")
        pl = _table(d["plant"], "plant", {"A", "B"}, {"A", "B"})
        A = _square(pl["A"], "plant.A")
        B = _matrix(pl["B"], "plant.B", rows=A.shape[0], what_rows=" (the size of A)")
        ld = _table(d["leader"], "leader", {"x0"}, {"x0"})
        leader = Leader(A=A, C=np.eye(A.shape[0]),
                        x0=_vector(ld["x0"], "leader.x0", A.shape[0], " (the size of A)"))
    else:
        if "plant" in d:
            raise _err("plant", "only allowed with mode = \"homogeneous\"")
        ld = _table(d["leader"], "leader", {"A", "C", "x0"}, {"A", "C", "x0"})
        A0 = _square(ld["A"], "leader.A")
        C0 = _matrix(ld["C"], "leader.C", cols=A0.shape[0], what_cols=" (the size of leader.A)")
        leader = Leader(A=A0, C=C0,
                        x0=_vector(ld["x0"], "leader.x0", A0.shape[0], " (the size of leader.A)"))

    fl = d["followers"]
    if not isinstance(fl, list) or not fl:
        raise _err("followers", "must be a non-empty array of tables ([[followers]])")
    followers: list[Follower] = []
    seen_ids: set[int] = set()
    for k, f in enumerate(fl):
        w = f"followers[{k}]"
        if mode == "homogeneous":
            f = _table(f, w, {"id", "x0", "disturbance"}, {"id", "x0"})
        else:
            f = _table(f, w, {"id", "A", "B", "C", "x0", "disturbance"},
                       {"id", "A", "B", "C", "x0"})
        fid = int(_num(f["id"], f"{w}.id", integer=True, positive=True))
        if fid in seen_ids:
            raise _err(f"{w}.id", f"duplicate follower id {fid}")
        seen_ids.add(fid)
        if mode == "homogeneous":
            Ai, Bi, Ci = leader.A, B, np.eye(leader.n)
        else:
            Ai = _square(f["A"], f"{w}.A")
            Bi = _matrix(f["B"], f"{w}.B", rows=Ai.shape[0], what_rows=" (the size of A)")
            Ci = _matrix(f["C"], f"{w}.C", rows=leader.q, cols=Ai.shape[0],
                         what_rows=" (the size of the leader's output, leader.C)",
                         what_cols=" (the size of A)")
        x0 = _vector(f["x0"], f"{w}.x0", Ai.shape[0], " (the size of A)")
        dist = (_disturbance(f["disturbance"], f"{w}.disturbance", Ai.shape[0])
                if "disturbance" in f else None)
        followers.append(Follower(fid, Ai, Bi, Ci, x0, dist))

    # -- graph -------------------------------------------------------------
    g = _table(d["graph"], "graph", {"edges"}, {"edges"})
    if not isinstance(g["edges"], list) or not g["edges"]:
        raise _err("graph.edges", "must be a non-empty list of {src, dst, weight}")
    agents = {0} | seen_ids
    edges: list[Edge] = []
    seen_edges: set[tuple[int, int]] = set()
    for k, e in enumerate(g["edges"]):
        w = f"graph.edges[{k}]"
        e = _table(e, w, {"src", "dst", "weight"}, {"src", "dst"})
        src = int(_num(e["src"], f"{w}.src", integer=True, nonneg=True))
        dst = int(_num(e["dst"], f"{w}.dst", integer=True, nonneg=True))
        wt = _num(e.get("weight", 1.0), f"{w}.weight", positive=True)
        if src not in agents:
            raise _err(f"{w}.src", f"agent {src} is not in the scenario")
        if dst not in seen_ids:
            raise _err(f"{w}.dst", f"agent {dst} is not a follower (the leader receives nothing)")
        if src == dst:
            raise _err(w, f"self-loop {src}->{dst}")
        if (src, dst) in seen_edges:
            raise _err(w, f"duplicate edge {src}->{dst}")
        seen_edges.add((src, dst))
        edges.append(Edge(src, dst, float(wt)))
    unreached = spanning_tree_unreached(tuple(f.id for f in followers), tuple(edges))
    if unreached:
        raise _err("graph.edges", "no directed spanning tree rooted at the leader: "
                   f"follower(s) {', '.join(map(str, unreached))} unreachable from agent 0")

    # -- links ---------------------------------------------------------------
    from netem.links import parse_links

    if not isinstance(d["links"], list):
        raise _err("links", "must be an array of tables ([[links]])")
    try:
        links = parse_links(d["links"], base_dir=base_dir, seed=seed, where="links")
    except ScenarioError:
        raise
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    have = {(lk.kind, lk.src, lk.dst): k for k, lk in enumerate(links)}
    for e in edges:
        if ("obs", e.src, e.dst) not in have:
            raise _err("links", f"graph edge {e.src}->{e.dst} has no delay profile "
                       f"(add [[links]] kind = \"obs\", src = {e.src}, dst = {e.dst})")
    for f in followers:
        if ("act", f.id, f.id) not in have:
            raise _err("links", f"follower {f.id}'s input link has no delay profile "
                       f"(add [[links]] kind = \"act\", src = {f.id}, dst = {f.id})")
    for (kind, src, dst), k in have.items():
        if kind == "obs" and (src, dst) not in seen_edges:
            raise _err(f"links[{k}]", f"obs link {src}->{dst} is not an edge of the graph")
        if kind == "act" and src not in seen_ids:
            raise _err(f"links[{k}]", f"act link of agent {src}, which is not a follower")

    # -- parameters ----------------------------------------------------------
    dz = _table(d.get("design", {}), "design",
                {"algorithm", "tau_bar", "tau_hat", "delta", "varepsilon", "chi", "solver",
                 "least_squares"})
    alg = dz.get("algorithm", 1)
    if alg not in (1, 2) or isinstance(alg, bool):
        raise _err("design.algorithm", f"must be 1 or 2, got {alg!r}")
    chi = dz.get("chi")
    if chi is not None:
        chi = float(_num(chi, "design.chi", positive=True))
    if alg == 2 and chi is None:
        raise _err("design.chi", "required with algorithm = 2")
    solver = dz.get("solver", "CLARABEL")
    if solver not in ("CLARABEL", "SCS"):
        raise _err("design.solver", f"must be CLARABEL or SCS, got {solver!r}")
    lsq = dz.get("least_squares", False)
    if not isinstance(lsq, bool):
        raise _err("design.least_squares", f"must be true or false, got {lsq!r}")
    design = DesignParams(
        algorithm=int(alg),
        tau_bar=float(_num(dz.get("tau_bar", 0.9), "design.tau_bar", nonneg=True)),
        tau_hat=float(_num(dz.get("tau_hat", 0.8), "design.tau_hat", nonneg=True)),
        delta=float(_num(dz.get("delta", 0.1), "design.delta", positive=True)),
        varepsilon=float(_num(dz.get("varepsilon", 0.3), "design.varepsilon", positive=True)),
        chi=chi, solver=solver, least_squares=lsq,
    )
    ob = _table(d.get("observer", {}), "observer", {"epsilon"})
    observer = ObserverParams(float(_num(ob.get("epsilon", 0.3), "observer.epsilon",
                                         positive=True)))
    rt = _table(d.get("runtime", {}), "runtime", {"duration", "tick_hz", "publish_hz", "phases"})
    duration = float(_num(rt.get("duration", 400.0), "runtime.duration", positive=True))
    tick_hz = float(_num(rt.get("tick_hz", 200.0), "runtime.tick_hz", positive=True))
    publish_hz = float(_num(rt.get("publish_hz", 100.0), "runtime.publish_hz", positive=True))
    if publish_hz > tick_hz:
        raise _err("runtime.publish_hz", f"must be <= tick_hz ({tick_hz}), got {publish_hz}")
    ratio = tick_hz / publish_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise _err("runtime.publish_hz", f"tick_hz / publish_hz must be an integer, got {ratio}")
    phases = rt.get("phases", [0.0, duration])
    if not isinstance(phases, list) or len(phases) < 2:
        raise _err("runtime.phases", "must be a list of at least two times")
    ph = tuple(float(_num(p, f"runtime.phases[{k}]", nonneg=True)) for k, p in enumerate(phases))
    if any(b <= a for a, b in zip(ph, ph[1:])):
        raise _err("runtime.phases", f"must be strictly increasing, got {list(ph)}")
    runtime = RuntimeParams(duration, tick_hz, publish_hz, ph)

    return Scenario(name=name, mode=mode, seed=seed, leader=leader,
                    followers=tuple(followers), edges=tuple(edges), links=tuple(links),
                    design=design, observer=observer, runtime=runtime, source=source)
