"""Bad inputs of the scenario format, shared by the parser tests and the schema's.

Each parser test module checks its cases' one-line messages; ``test_schema.py`` embeds
every case in a whole scenario file and checks that the shipped JSON Schema refuses it
too (or, for the few rules no JSON Schema can state, that it is listed as such).
"""

from __future__ import annotations

#: A valid link table (obs 0 -> 1), the base of :data:`BAD_LINKS`.
BASE = {"kind": "obs", "src": 0, "dst": 1, "profile": {"kind": "constant", "value": 1.0}}


def with_(**kw):
    d = dict(BASE)
    d.update(kw)
    return d


#: ``(link table, message regex)``: parse_link refuses each, naming the field.
BAD_LINKS = [
    (with_(colour="red"), r"^links\[0\]\.colour: unknown key"),
    (with_(kind="tel"), r"^links\[0\]\.kind: must be one of obs, act, got 'tel'$"),
    (with_(src=-1), r"^links\[0\]\.src: must be >= 0, got -1$"),
    (with_(dst=1.5), r"^links\[0\]\.dst: must be an integer, got 1\.5$"),
    (with_(src=True), r"^links\[0\]\.src: must be an integer"),
    (with_(kind="act", src=1, dst=2), r"^links\[0\]\.dst: an act link"),
    (with_(src=1, dst=1), r"^links\[0\]\.dst: an obs link"),
    ({"kind": "obs", "src": 0, "dst": 1}, r"^links\[0\]\.profile: required$"),
    (with_(profile={"kind": "sin", "offset": 6, "amp": 1, "omega": "x"}),
     r"^links\[0\]\.profile\.omega: must be a finite number, got 'x'$"),
    (with_(ordering="lifo"), r"^links\[0\]\.ordering: must be one of exact, fifo"),
    (with_(jitter={"dist": "cauchy", "scale": 1}), r"^links\[0\]\.jitter\.dist: must be one of"),
    (with_(jitter={"dist": "normal", "scale": -1}), r"^links\[0\]\.jitter\.scale: must be >= 0"),
    (with_(jitter={"dist": "normal", "scale": 1, "shape": 2}),
     r"^links\[0\]\.jitter\.shape: unknown key"),
    (with_(jitter={"dist": "pareto", "scale": 1}), r"^links\[0\]\.jitter\.shape: required"),
    (with_(loss={"model": "bernoulli", "p": 1.5}),
     r"^links\[0\]\.loss\.p: must be a probability in \[0, 1\]"),
    (with_(loss={"model": "gilbert", "p_gb": 0.1}), r"^links\[0\]\.loss\.p_bg: required"),
    (with_(loss={"model": "bernoulli", "p": 0.1, "p_gb": 0.1}),
     r"^links\[0\]\.loss\.p_gb: unknown key"),
    (with_(duplicate=float("inf")), r"^links\[0\]\.duplicate: must be a finite number"),
    (with_(seed="abc"), r"^links\[0\]\.seed: must be an integer"),
    (with_(queue_limit=0), r"^links\[0\]\.queue_limit: must be >= 1"),
    ("obs 0 1", r"^links\[0\]: must be a table"),
]

#: ``(profile table, message regex)``: parse_profile(table, where="p") refuses each.
BAD_PROFILES = [
    ({"kind": "sin", "offset": 6, "amp": 1, "omega": "x"},
     r"^p\.omega: must be a finite number, got 'x'$"),
    ({"kind": "sin", "offset": 6, "amp": 1}, r"^p\.omega: required$"),
    ({"kind": "sin", "offset": 6, "amp": 1, "omega": float("nan")}, r"^p\.omega: must be a finite"),
    ({"kind": "sin", "offset": 6, "amp": True, "omega": 1}, r"^p\.amp: must be a finite"),
    ({"kind": "constant", "value": 1, "extra": 2}, r"^p\.extra: unknown key"),
    ({"kind": "poly", "c": [1]}, r"^p\.kind: must be one of"),
    ({"value": 1}, r"^p\.kind: required"),
    ({"kind": "sum", "terms": []}, r"^p\.terms: must be a non-empty list"),
    ({"kind": "sum", "terms": [{"kind": "constant", "value": "6"}]},
     r"^p\.terms\[0\]\.value: must be a finite"),
    ("6 + sin(t)", r"^p: must be a table"),
]

#: ``(fault table, message)``: check_faults(parse_faults([table])) on paper_a's links refuses
#: each.
BAD_FAULTS = [
    ({"kind": "crash", "at": 1.0}, "faults[0].kind"),
    ({"kind": "kill", "target": "agnet3", "at": 1.0}, "faults[0].target: expected agent<i>"),
    ({"kind": "kill", "target": "agent9", "at": 1.0}, "faults[0].target: agent 9 is not"),
    ({"kind": "kill", "target": "netem", "at": -1.0}, "faults[0].at"),
    ({"kind": "outage", "links": ["obs/9/9"], "start": 1.0, "stop": 2.0}, "faults[0].links[0]"),
    ({"kind": "outage", "links": ["x"], "start": 1.0, "stop": 2.0}, "faults[0].links[0]"),
    ({"kind": "outage", "links": ["obs/2/3"], "start": 2.0, "stop": 2.0}, "faults[0].stop"),
    ({"kind": "outage", "links": ["obs/2/3"], "start": 1.0, "stop": 2.0, "p": 1}, "faults[0].p"),
    ({"kind": "loss", "links": ["obs/2/3"], "start": 1.0, "stop": 2.0, "p": 2.0}, "faults[0].p"),
    ({"kind": "partition", "agents": [3], "others": [3], "start": 1.0, "stop": 2.0}, "others"),
    ({"kind": "partition", "agents": [0, 1, 2, 3, 4], "start": 1.0, "stop": 2.0}, "cuts no link"),
    ({"kind": "profile", "links": ["obs/0/1"], "at": 1.0, "profile": {"kind": "sin"}},
     "faults[0].profile"),
]


def _set(path, value):
    """A mutation of a document: ``path`` (keys and list indices) set to ``value``."""
    def mutate(d):
        *head, last = path
        for k in head:
            d = d[k]
        if value is DELETE:
            del d[last]
        else:
            d[last] = value
    return mutate


DELETE = object()

#: ``(id, base file, mutation, field)``: the parser refuses paper_a (or homogeneous) so
#: mutated with a message that starts with ``field``.
BAD_FILES = [
    ("unknown top key", "paper_a", _set(["colour"], "red"), "colour"),
    ("unknown follower key", "paper_a", _set(["followers", 1, "mass"], 1), "followers[1].mass"),
    ("unknown design key", "paper_a", _set(["design", "tau_max"], 1), "design.tau_max"),
    ("unknown leader key", "paper_a", _set(["leader", "B"], [[1.0]]), "leader.B"),
    ("unknown edge key", "paper_a", _set(["graph", "edges", 0, "delay"], 1),
     "graph.edges[0].delay"),
    ("missing B", "paper_a", _set(["followers", 2, "B"], DELETE), "followers[2].B"),
    ("missing leader", "paper_a", _set(["leader"], DELETE), "leader"),
    ("missing links", "paper_a", _set(["links"], DELETE), "links"),
    ("B rows", "paper_a", _set(["followers", 2, "B"], [[0.0, 0.0]] * 5), "followers[2].B"),
    ("C shape", "paper_a", _set(["followers", 0, "C"], [[1.0, 0.0], [0.0, 1.0]]),
     "followers[0].C"),
    ("A not square", "paper_a", _set(["followers", 0, "A"], [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
     "followers[0].A"),
    ("x0 size", "paper_a", _set(["leader", "x0"], [1.0]), "leader.x0"),
    ("ragged A", "paper_a", _set(["followers", 0, "A", 1], [0.0, 1.0]), "followers[0].A"),
    ("A entry nan", "paper_a", _set(["followers", 1, "A", 0, 0], float("nan")),
     "followers[1].A[0][0]"),
    ("epsilon inf", "paper_a", _set(["observer", "epsilon"], float("inf")), "observer.epsilon"),
    ("negative delta", "paper_a", _set(["design", "delta"], -0.1), "design.delta"),
    ("x0 entry string", "paper_a", _set(["followers", 1, "x0", 0], "a"), "followers[1].x0[0]"),
    ("edge from unknown agent", "paper_a", _set(["graph", "edges", 0, "src"], 9),
     "graph.edges[0].src"),
    ("duplicate follower id", "paper_a", _set(["followers", 1, "id"], 1), "followers[1].id"),
    ("algorithm 3", "paper_a", _set(["design", "algorithm"], 3), "design.algorithm"),
    ("algorithm 1.0", "paper_a", _set(["design", "algorithm"], 1.0), "design.algorithm"),
    ("publish over tick", "paper_a", _set(["runtime", "publish_hz"], 300.0),
     "runtime.publish_hz"),
    ("phases decrease", "paper_a", _set(["runtime", "phases"], [0.0, 300.0, 200.0]),
     "runtime.phases"),
    ("format", "paper_a", _set(["format"], "other"), "format"),
    ("version", "paper_a", _set(["version"], 2), "version"),
    ("version true", "paper_a", _set(["version"], True), "version"),
    ("publication", "paper_a", _set(["runtime", "publication"], "sideways"),
     "runtime.publication"),
    ("mode", "paper_a", _set(["mode"], "mixed"), "mode"),
    ("name with slash", "paper_a", _set(["name"], "a/b"), "name"),
    ("seed negative", "paper_a", _set(["seed"], -1), "seed"),
    ("seed float", "paper_a", _set(["seed"], 1.0), "seed"),
    ("weight zero", "paper_a", _set(["graph", "edges", 0, "weight"], 0.0),
     "graph.edges[0].weight"),
    ("disturbance stop before start", "paper_a",
     _set(["followers", 0, "disturbance", "stop"], 100.0), "followers[0].disturbance.stop"),
    ("supervision policy", "paper_a", _set(["runtime", "supervision"], {"agents": "sometimes"}),
     "runtime.supervision.agents"),
    ("backoff_max under backoff", "paper_a",
     _set(["runtime", "supervision"], {"backoff": 2.0, "backoff_max": 1.0}),
     "runtime.supervision.backoff_max"),
    ("watchdog negative", "paper_a", _set(["runtime", "supervision"], {"watchdog": -1.0}),
     "runtime.supervision.watchdog"),
    ("plant in heterogeneous", "paper_a", _set(["plant"], {"A": [[0.0]], "B": [[1.0]]}), "plant"),
    ("A in homogeneous", "homogeneous", _set(["followers", 0, "A"], [[0.0]]), "followers[0].A"),
    ("no plant in homogeneous", "homogeneous", _set(["plant"], DELETE), "plant"),
    ("plant B rows", "homogeneous", _set(["plant", "B"], [[0.0], [2.0]]), "plant.B"),
    ("negative delay", "paper_a", _set(["links", 3, "profile"], {
        "kind": "sin", "offset": 2.0, "amp": 4.0, "omega": 1.0}), "links[3].profile"),
    ("link not in graph", "paper_a", _set(["links", 0, "dst"], 3), "links"),
]

#: What no JSON Schema can state, so the shipped schema accepts these bad inputs and only
#: the parser refuses them (docs/scenario.md, "What the schema cannot say"), by case id.
BEYOND_SCHEMA = {
    # equality or difference of two fields of one table (act: src == dst; obs: src != dst)
    "link 5", "link 6",
    # shapes that depend on other fields
    "B rows", "C shape", "A not square", "x0 size", "ragged A", "plant B rows",
    # a number JSON has no notation for
    "A entry nan", "epsilon inf", "profile 2",
    # an integer written as a float: JSON Schema counts 1.0 as an integer
    "algorithm 1.0", "seed float",
    # relations between fields and between tables
    "edge from unknown agent", "duplicate follower id", "publish over tick", "phases decrease",
    "disturbance stop before start", "backoff_max under backoff", "link not in graph",
    "fault 2", "fault 4", "fault 6", "fault 9", "fault 10",
    # a delay that goes negative over the run: a property of the formula over time
    "negative delay",
}
