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

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from mascore import validators as val
from mascore.errors import ConfigError, ScenarioError
from mascore.files import read_document
from scenario import schema as S
from scenario.faults import check_faults, parse_faults
from scenario.links import parse_links
from scenario.records import (DesignParams, Disturbance, Edge, Follower, Leader, ObserverParams,
                              RuntimeParams, Scenario, Supervision)

__all__ = ["load_scenario", "parse_scenario", "spanning_tree_unreached", "FORMAT", "VERSION",
           "MODES", "SOLVERS", "Disturbance", "Leader", "Follower", "Edge", "DesignParams",
           "ObserverParams", "RuntimeParams", "Scenario"]

FORMAT = "mas-scenario"
VERSION = 1
MODES = ("heterogeneous", "homogeneous")
SOLVERS = ("CLARABEL", "SCS")


# --------------------------------------------------------------------------
# Strict parsing helpers: the key sets, scalar rules and defaults come from the schema
# (scenario.schema); what follows is what a schema cannot say.


def _err(where: str, msg: str) -> ScenarioError:
    return val.fail(where, msg, ScenarioError)


def _matrix(v: Any, where: str, rows: int | None = None, cols: int | None = None,
            why: str = "") -> np.ndarray:
    return val.matrix(v, where, rows, cols, why=why, error=ScenarioError)


def _vector(v: Any, where: str, n: int | None = None, why: str = "") -> np.ndarray:
    return val.vector(v, where, n, why=why, error=ScenarioError)


def _square(v: Any, where: str) -> np.ndarray:
    return val.matrix(v, where, square=True, error=ScenarioError)


def _list(node: S.Array, v: Any, where: str, what: str) -> list:
    return val.array(v, where, nonempty=node.nonempty, what=what, error=ScenarioError)


def _disturbance(d: Any, where: str, n: int) -> Disturbance:
    d = S.DISTURBANCE.read(d, where)
    start, stop = d["start"], d["stop"]
    if stop <= start:
        raise _err(f"{where}.stop", f"must be > start ({start}), got {stop}")
    terms_node = S.DISTURBANCE.fields["terms"]
    terms = _list(terms_node, d["terms"], f"{where}.terms", "a non-empty list of tables")
    vecs, oms, phs = [], [], []
    for k, t in enumerate(terms):
        w = f"{where}.terms[{k}]"
        t = terms_node.item.read(t, w)
        vecs.append(_vector(t["vector"], f"{w}.vector", n, " (the follower's state size)"))
        oms.append(t["omega"])
        phs.append(t["phase"])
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
    data = dict(data)
    mode = val.choice(data.get("mode", "heterogeneous"), "mode", MODES, error=ScenarioError)
    if mode == "heterogeneous" and "plant" in data:
        raise _err("plant", "only allowed with mode = \"homogeneous\"")
    if mode == "homogeneous" and "plant" not in data:
        raise _err("plant", "missing (a homogeneous scenario has one [plant] A, B)")
    top = S.SCENARIO.variants[mode]
    d = top.read(data, "")
    if d["format"] != FORMAT:
        raise _err("format", f"must be {FORMAT!r}, got {d['format']!r}")
    if isinstance(d["version"], bool) or d["version"] != VERSION:   # true == 1 in Python
        raise _err("version", f"unsupported version {d['version']!r} (this reader: {VERSION})")
    name, seed = d["name"], d["seed"]

    # -- leader and plants -------------------------------------------------
    ld = top.fields["leader"].read(d["leader"], "leader")
    if mode == "homogeneous":
        pl = top.fields["plant"].read(d["plant"], "plant")
        A = _square(pl["A"], "plant.A")
        B = _matrix(pl["B"], "plant.B", rows=A.shape[0], why=" (the size of A)")
        leader = Leader(A=A, C=np.eye(A.shape[0]),
                        x0=_vector(ld["x0"], "leader.x0", A.shape[0], " (the size of A)"))
    else:
        A0 = _square(ld["A"], "leader.A")
        C0 = _matrix(ld["C"], "leader.C", cols=A0.shape[0], why=" (the size of leader.A)")
        leader = Leader(A=A0, C=C0,
                        x0=_vector(ld["x0"], "leader.x0", A0.shape[0], " (the size of leader.A)"))

    fnode = top.fields["followers"]
    fl = _list(fnode, d["followers"], "followers", "a non-empty array of tables ([[followers]])")
    followers: list[Follower] = []
    seen_ids: set[int] = set()
    for k, f in enumerate(fl):
        w = f"followers[{k}]"
        f = fnode.item.read(f, w)
        fid = f["id"]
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
                if f["disturbance"] is not None else None)
        followers.append(Follower(fid, Ai, Bi, Ci, x0, dist))

    # -- graph -------------------------------------------------------------
    g = top.fields["graph"].read(d["graph"], "graph")
    enode = top.fields["graph"].fields["edges"]
    agents = {0} | seen_ids
    edges: list[Edge] = []
    seen_edges: set[tuple[int, int]] = set()
    for k, e in enumerate(_list(enode, g["edges"], "graph.edges",
                                "a non-empty list of {src, dst, weight}")):
        w = f"graph.edges[{k}]"
        e = enode.item.read(e, w)
        src, dst, wt = e["src"], e["dst"], e["weight"]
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

    # -- parameters ----------------------------------------------------------
    dz = S.DESIGN.read(d["design"], "design")
    if dz["algorithm"] == 2 and dz["chi"] is None:
        raise _err("design.chi", "required with algorithm = 2")
    design = DesignParams(**dz)
    observer = ObserverParams(**S.OBSERVER.read(d["observer"], "observer"))
    runtime = _runtime(d["runtime"])

    # -- links ---------------------------------------------------------------
    _list(top.fields["links"], d["links"], "links", "an array of tables ([[links]])")
    try:
        links = parse_links(d["links"], base_dir=base_dir, seed=seed, where="links",
                            horizon=runtime.duration, default_semantics=d["semantics"])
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

    # -- faults --------------------------------------------------------------
    try:
        faults = check_faults(parse_faults(d["faults"], base_dir=base_dir),
                              [lk.name for lk in links], agents)
    except ScenarioError:
        raise
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None

    return Scenario(name=name, mode=mode, seed=seed, leader=leader,
                    followers=tuple(followers), edges=tuple(edges), links=tuple(links),
                    design=design, observer=observer, runtime=runtime, faults=faults,
                    source=source, document=data, base_dir=base_dir)


def _runtime(v: Any) -> RuntimeParams:
    rt = S.RUNTIME.read(v, "runtime")
    duration, tick_hz, publish_hz = rt["duration"], rt["tick_hz"], rt["publish_hz"]
    if publish_hz > tick_hz:
        raise _err("runtime.publish_hz", f"must be <= tick_hz ({tick_hz}), got {publish_hz}")
    ratio = tick_hz / publish_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise _err("runtime.publish_hz", f"tick_hz / publish_hz must be an integer, got {ratio}")
    pnode = S.RUNTIME.fields["phases"]
    phases = _list(pnode, rt["phases"] if rt["phases"] is not None else [0.0, duration],
                   "runtime.phases", "a list of at least two times")
    if len(phases) < 2:
        raise _err("runtime.phases", f"must be a list of at least two times, got {phases!r}")
    ph = tuple(pnode.item.check(p, f"runtime.phases[{k}]") for k, p in enumerate(phases))
    if any(b <= a for a, b in zip(ph, ph[1:])):
        raise _err("runtime.phases", f"must be strictly increasing, got {list(ph)}")
    return RuntimeParams(duration, tick_hz, publish_hz, ph, rt["checkpoint_period"],
                         rt["max_age"], _supervision(rt["supervision"]), rt["publication"])


def _supervision(v: Any) -> Supervision:
    sv = S.SUPERVISION.read(v, "runtime.supervision")
    if sv["backoff_max"] < sv["backoff"]:
        raise _err("runtime.supervision.backoff_max",
                   f"must be >= backoff ({sv['backoff']:g}), got {sv['backoff_max']:g}")
    return Supervision(**sv)
