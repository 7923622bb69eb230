"""The scenario file: strict loading into frozen dataclasses.

A scenario (TOML, ``format = "mas-scenario"``, ``version = 1``) holds the
leader (A0, C0, x0), the followers (A_i, B_i, C_i, x0, disturbance) or, in
``mode = "homogeneous"``, one shared ``[plant]`` (A, B), the graph, a delay
profile for every communication link and every follower's input link
(parsed by :func:`scenario.links.parse_links`), and the design, observer and
runtime parameters.  ``deploy/scenarios/paper_a.toml`` is the annotated
example.

Every problem is refused with a :class:`mascore.errors.ScenarioError`
whose one-line message starts with the offending field, e.g.
``followers[2].B: expected 6 rows (the size of A), got 5``.  Refused: unknown
keys, missing keys, wrong dimensions, non-finite numbers, duplicate ids, edges
to unknown agents, a graph with no spanning tree rooted at the leader, a
graph edge or follower without a delay profile, a link that is not in the
graph, a delay profile that goes negative within ``runtime.duration`` without
``clip = true`` (:func:`scenario.profiles.first_negative`).

The records themselves live in :mod:`scenario.records` and are
re-exported here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from mascore import validators as val
from mascore.errors import ConfigError, ScenarioError
from mascore.files import read_document
from scenario.faults import check_faults, parse_faults
from scenario.links import SEMANTICS, parse_links
from scenario.records import (RESTART_POLICIES, DesignParams, Disturbance, Edge, Follower, Leader,
                              ObserverParams, RuntimeParams, Scenario, Supervision)

__all__ = ["load_scenario", "parse_scenario", "spanning_tree_unreached", "FORMAT", "VERSION",
           "MODES", "SOLVERS", "Disturbance", "Leader", "Follower", "Edge", "DesignParams",
           "ObserverParams", "RuntimeParams", "Scenario"]

FORMAT = "mas-scenario"
VERSION = 1
MODES = ("heterogeneous", "homogeneous")
SOLVERS = ("CLARABEL", "SCS")


# --------------------------------------------------------------------------
# Strict parsing helpers


def _err(where: str, msg: str) -> ScenarioError:
    return val.fail(where, msg, ScenarioError)


def _table(d: Any, where: str, allowed: set[str], required: set[str] = frozenset()) -> Mapping:
    return val.table(d, where, sorted(allowed), sorted(required), error=ScenarioError)


def _num(v: Any, where: str, *, positive=False, nonneg=False, integer=False) -> float:
    if integer:
        return val.integer(v, where, minimum=1 if positive else 0 if nonneg else None,
                           error=ScenarioError)
    rule = val.positive if positive else val.nonnegative if nonneg else val.number
    return rule(v, where, error=ScenarioError)


def _matrix(v: Any, where: str, rows: int | None = None, cols: int | None = None,
            why: str = "") -> np.ndarray:
    return val.matrix(v, where, rows, cols, why=why, error=ScenarioError)


def _vector(v: Any, where: str, n: int | None = None, why: str = "") -> np.ndarray:
    return val.vector(v, where, n, why=why, error=ScenarioError)


def _square(v: Any, where: str) -> np.ndarray:
    return val.matrix(v, where, square=True, error=ScenarioError)


def _disturbance(d: Any, where: str, n: int) -> Disturbance:
    d = _table(d, where, {"start", "stop", "terms"}, {"terms"})
    start = _num(d.get("start", 0.0), f"{where}.start", nonneg=True)
    stop = _num(d["stop"], f"{where}.stop") if "stop" in d else math.inf
    if stop <= start:
        raise _err(f"{where}.stop", f"must be > start ({start}), got {stop}")
    terms = val.array(d["terms"], f"{where}.terms", nonempty=True,
                      what="a non-empty list of tables", error=ScenarioError)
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

_TOP = {"format", "version", "name", "mode", "seed", "semantics", "leader", "plant",
        "followers", "graph", "links", "design", "observer", "runtime", "faults"}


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
    if not isinstance(data, Mapping):
        raise _err("scenario", f"must be a table, got {val.shown(data)}")
    d = _table(dict(data), "", _TOP, {"format", "version", "name", "leader", "followers",
                                       "graph", "links"})
    if d["format"] != FORMAT:
        raise _err("format", f"must be {FORMAT!r}, got {d['format']!r}")
    if d["version"] != VERSION:
        raise _err("version", f"unsupported version {d['version']!r} (this reader: {VERSION})")
    name = val.string(d["name"], "name", forbidden="/*", error=ScenarioError)
    mode = val.choice(d.get("mode", "heterogeneous"), "mode", MODES, error=ScenarioError)
    seed = int(_num(d.get("seed", 0), "seed", integer=True, nonneg=True))

    # -- leader and plants -------------------------------------------------
    if mode == "homogeneous":
        if "plant" not in d:
            raise _err("plant", "missing (a homogeneous scenario has one [plant] A, B)")
        pl = _table(d["plant"], "plant", {"A", "B"}, {"A", "B"})
        A = _square(pl["A"], "plant.A")
        B = _matrix(pl["B"], "plant.B", rows=A.shape[0], why=" (the size of A)")
        ld = _table(d["leader"], "leader", {"x0"}, {"x0"})
        leader = Leader(A=A, C=np.eye(A.shape[0]),
                        x0=_vector(ld["x0"], "leader.x0", A.shape[0], " (the size of A)"))
    else:
        if "plant" in d:
            raise _err("plant", "only allowed with mode = \"homogeneous\"")
        ld = _table(d["leader"], "leader", {"A", "C", "x0"}, {"A", "C", "x0"})
        A0 = _square(ld["A"], "leader.A")
        C0 = _matrix(ld["C"], "leader.C", cols=A0.shape[0], why=" (the size of leader.A)")
        leader = Leader(A=A0, C=C0,
                        x0=_vector(ld["x0"], "leader.x0", A0.shape[0], " (the size of leader.A)"))

    fl = val.array(d["followers"], "followers", nonempty=True,
                   what="a non-empty array of tables ([[followers]])", error=ScenarioError)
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
            Bi = _matrix(f["B"], f"{w}.B", rows=Ai.shape[0], why=" (the size of A)")
            Ci = _matrix(f["C"], f"{w}.C", rows=leader.q, cols=Ai.shape[0],
                         why=" (leader.C's rows by the size of A)")
        x0 = _vector(f["x0"], f"{w}.x0", Ai.shape[0], " (the size of A)")
        dist = (_disturbance(f["disturbance"], f"{w}.disturbance", Ai.shape[0])
                if "disturbance" in f else None)
        followers.append(Follower(fid, Ai, Bi, Ci, x0, dist))

    # -- graph -------------------------------------------------------------
    g = _table(d["graph"], "graph", {"edges"}, {"edges"})
    val.array(g["edges"], "graph.edges", nonempty=True,
              what="a non-empty list of {src, dst, weight}", error=ScenarioError)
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
    val.array(d["links"], "links", what="an array of tables ([[links]])", error=ScenarioError)
    rt_table = d.get("runtime", {})
    horizon = (rt_table.get("duration", 400.0) if isinstance(rt_table, Mapping) else 400.0)
    horizon = float(_num(horizon, "runtime.duration", positive=True))
    try:
        semantics = val.choice(d.get("semantics", "network"), "semantics", SEMANTICS,
                               error=ScenarioError)
        links = parse_links(d["links"], base_dir=base_dir, seed=seed, where="links",
                            horizon=horizon, default_semantics=semantics)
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
    alg = val.choice(dz.get("algorithm", 1), "design.algorithm", (1, 2), error=ScenarioError)
    chi = dz.get("chi")
    if chi is not None:
        chi = float(_num(chi, "design.chi", positive=True))
    if alg == 2 and chi is None:
        raise _err("design.chi", "required with algorithm = 2")
    solver = val.choice(dz.get("solver", "CLARABEL"), "design.solver", SOLVERS,
                        error=ScenarioError)
    lsq = val.boolean(dz.get("least_squares", False), "design.least_squares", error=ScenarioError)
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
    rt = _table(d.get("runtime", {}), "runtime", {"duration", "tick_hz", "publish_hz", "phases",
                                                  "checkpoint_period", "max_age", "supervision"})
    duration = float(_num(rt.get("duration", 400.0), "runtime.duration", positive=True))
    tick_hz = float(_num(rt.get("tick_hz", 200.0), "runtime.tick_hz", positive=True))
    publish_hz = float(_num(rt.get("publish_hz", 100.0), "runtime.publish_hz", positive=True))
    if publish_hz > tick_hz:
        raise _err("runtime.publish_hz", f"must be <= tick_hz ({tick_hz}), got {publish_hz}")
    ratio = tick_hz / publish_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise _err("runtime.publish_hz", f"tick_hz / publish_hz must be an integer, got {ratio}")
    phases = val.array(rt.get("phases", [0.0, duration]), "runtime.phases",
                       what="a list of at least two times", error=ScenarioError)
    if len(phases) < 2:
        raise _err("runtime.phases", f"must be a list of at least two times, got {phases!r}")
    ph = tuple(float(_num(p, f"runtime.phases[{k}]", nonneg=True)) for k, p in enumerate(phases))
    if any(b <= a for a, b in zip(ph, ph[1:])):
        raise _err("runtime.phases", f"must be strictly increasing, got {list(ph)}")
    ckpt = float(_num(rt.get("checkpoint_period", 1.0), "runtime.checkpoint_period",
                      positive=True))
    max_age = rt.get("max_age")
    if max_age is not None:
        max_age = float(_num(max_age, "runtime.max_age", positive=True))
    runtime = RuntimeParams(duration, tick_hz, publish_hz, ph, ckpt, max_age,
                            _supervision(rt.get("supervision", {})))

    # -- faults --------------------------------------------------------------
    try:
        faults = check_faults(parse_faults(d.get("faults", []), base_dir=base_dir),
                              [lk.name for lk in links], agents)
    except ScenarioError:
        raise
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None

    return Scenario(name=name, mode=mode, seed=seed, leader=leader,
                    followers=tuple(followers), edges=tuple(edges), links=tuple(links),
                    design=design, observer=observer, runtime=runtime, faults=faults,
                    source=source)


def _supervision(v: Any) -> Supervision:
    w = "runtime.supervision"
    sv = _table(v, w, {"agents", "netem", "router", "monitor", "limit", "backoff",
                       "backoff_max", "window", "watchdog", "startup_timeout"})
    base = Supervision()
    pol = {k: val.choice(sv.get(k, getattr(base, k)), f"{w}.{k}", RESTART_POLICIES,
                         error=ScenarioError)
           for k in ("agents", "netem", "router", "monitor")}
    limit = int(_num(sv.get("limit", base.limit), f"{w}.limit", integer=True, nonneg=True))
    backoff = float(_num(sv.get("backoff", base.backoff), f"{w}.backoff", positive=True))
    bmax = float(_num(sv.get("backoff_max", base.backoff_max), f"{w}.backoff_max",
                      positive=True))
    if bmax < backoff:
        raise _err(f"{w}.backoff_max", f"must be >= backoff ({backoff:g}), got {bmax:g}")
    window = (float(_num(sv["window"], f"{w}.window", positive=True)) if "window" in sv
              else base.window)
    watchdog = float(_num(sv.get("watchdog", base.watchdog), f"{w}.watchdog", nonneg=True))
    startup = float(_num(sv.get("startup_timeout", base.startup_timeout),
                         f"{w}.startup_timeout", positive=True))
    return Supervision(**pol, limit=limit, backoff=backoff, backoff_max=bmax, window=window,
                       watchdog=watchdog, startup_timeout=startup)
