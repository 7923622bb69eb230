"""The scenario format, described once: every table, its keys, their rules, defaults and docs.

Three things come from this description:

- the parsers' key sets and scalar rules (:meth:`Table.read`: unknown keys refused,
  required keys demanded, numbers, integers, booleans, strings and choices checked and
  defaults filled, with the one-line messages of :mod:`mascore.validators`); what no
  schema can say (dimensions, the graph's spanning tree, links that match the graph,
  delays that go negative) stays in :mod:`scenario.parse` and its helpers;
- the shipped JSON Schema, ``scenario/mas-scenario.schema.json``
  (:func:`json_schema`; ``python -m scenario schema`` writes it), which TOML editors
  such as Taplo and Tombi use for completion and checks;
- the field reference of docs/scenario.md (:func:`reference`, ``python -m scenario
  reference``).

``tests/scenario/test_schema.py`` fails when either generated text drifts from this
module, and checks the JSON Schema against the parser on every bad-input case.

Adding a field is one entry here (its rule, default and doc) plus the code that uses it.
Defaults are the records' own (:mod:`scenario.records`), so they too are written once.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mascore import validators as val
from mascore.errors import ScenarioError
from scenario.records import DesignParams, ObserverParams, RuntimeParams, Supervision

__all__ = ["Node", "Num", "Int", "Bool", "Str", "Choice", "Const", "Matrix", "Vector", "Array",
           "Table", "Union", "ABSENT", "SCENARIO", "LINK", "PROFILE", "JITTER", "LOSS", "FAULT",
           "json_schema", "reference", "SCHEMA_ID"]

SCHEMA_ID = "https://mas-delay.invalid/mas-scenario-1.schema.json"
#: A default that is no value: the key may be left out, and then means "none".
ABSENT: Any = None


class _Required:
    def __repr__(self) -> str:
        return "required"


REQUIRED: Any = _Required()


# --------------------------------------------------------------------------- nodes


@dataclass(frozen=True)
class Node:
    """One value of the format: its doc, its default (``REQUIRED``: none), its JSON Schema."""

    doc: str = ""
    default: Any = REQUIRED

    scalar = False

    def check(self, v: Any, where: str, error: type = ScenarioError) -> Any:
        """Validate a scalar (structured values are the parser's)."""
        return v

    def json(self) -> dict:
        raise NotImplementedError

    def type_text(self) -> str:
        raise NotImplementedError

    def _with_doc(self, d: dict) -> dict:
        if self.doc:
            d["description"] = self.doc
        if self.default is not REQUIRED and self.default is not None \
                and not (isinstance(self.default, float) and self.default == float("inf")):
            d["default"] = self.default
        return d


_NUM_RULES = {
    "number": (val.number, {}, "number"),
    "positive": (val.positive, {"exclusiveMinimum": 0}, "number > 0"),
    "nonneg": (val.nonnegative, {"minimum": 0}, "number >= 0"),
    "probability": (val.probability, {"minimum": 0, "maximum": 1}, "probability in [0, 1]"),
}


@dataclass(frozen=True)
class Num(Node):
    """A finite number; ``rule``: number, positive, nonneg or probability."""

    rule: str = "number"
    scalar = True

    def check(self, v, where, error=ScenarioError):
        return _NUM_RULES[self.rule][0](v, where, error=error)

    def json(self):
        return self._with_doc({"type": "number", **_NUM_RULES[self.rule][1]})

    def type_text(self):
        return _NUM_RULES[self.rule][2]


@dataclass(frozen=True)
class Int(Node):
    """An integer (not a float such as ``1.0``, not a boolean), at least ``minimum``."""

    minimum: int | None = None
    scalar = True

    def check(self, v, where, error=ScenarioError):
        return val.integer(v, where, minimum=self.minimum, error=error)

    def json(self):
        d: dict = {"type": "integer"}
        if self.minimum is not None:
            d["minimum"] = self.minimum
        return self._with_doc(d)

    def type_text(self):
        return "integer" + (f" >= {self.minimum}" if self.minimum is not None else "")


@dataclass(frozen=True)
class Bool(Node):
    scalar = True

    def check(self, v, where, error=ScenarioError):
        return val.boolean(v, where, error=error)

    def json(self):
        return self._with_doc({"type": "boolean"})

    def type_text(self):
        return "true or false"


@dataclass(frozen=True)
class Str(Node):
    """A non-empty string without any character of ``forbidden``; or matching ``pattern``."""

    forbidden: str = ""
    pattern: str = ""
    scalar = True

    def check(self, v, where, error=ScenarioError):
        return val.string(v, where, forbidden=self.forbidden, error=error)

    def json(self):
        d: dict = {"type": "string", "minLength": 1}
        if self.forbidden:
            d["pattern"] = "^[^" + "".join("\\" + c for c in self.forbidden) + "]*$"
        if self.pattern:
            d["pattern"] = self.pattern
        return self._with_doc(d)

    def type_text(self):
        if self.forbidden:
            return "string without " + " ".join(f"`{c}`" for c in self.forbidden)
        return "string"


@dataclass(frozen=True)
class Choice(Node):
    """One of ``values`` (compared by type: ``1`` is not ``1.0``)."""

    values: tuple = ()
    scalar = True

    def check(self, v, where, error=ScenarioError):
        return val.choice(v, where, self.values, error=error)

    def json(self):
        d: dict = {"enum": list(self.values)}
        if all(isinstance(v, int) for v in self.values):
            d["type"] = "integer"
        return self._with_doc(d)

    def type_text(self):
        return " \\| ".join(json.dumps(v) for v in self.values)


@dataclass(frozen=True)
class Const(Node):
    """Exactly ``value`` (the parser says what it expected)."""

    value: Any = None
    scalar = True

    def json(self):
        return self._with_doc({"const": self.value})

    def type_text(self):
        return json.dumps(self.value)


@dataclass(frozen=True)
class Matrix(Node):
    """A non-empty list of equal-length rows of numbers (its shape is checked by the parser)."""

    def json(self):
        return self._with_doc({"type": "array", "minItems": 1, "items": {
            "type": "array", "minItems": 1, "items": {"type": "number"}}})

    def type_text(self):
        return "matrix (list of rows)"


@dataclass(frozen=True)
class Vector(Node):
    def json(self):
        return self._with_doc({"type": "array", "minItems": 1, "items": {"type": "number"}})

    def type_text(self):
        return "list of numbers"


@dataclass(frozen=True)
class Array(Node):
    """A list of ``item`` (at least one when ``nonempty``; no repeats when ``unique``)."""

    item: Node = field(default_factory=Node)
    nonempty: bool = False
    unique: bool = False

    def json(self):
        d: dict = {"type": "array", "items": self.item.json()}
        d["items"].pop("description", None)
        if self.nonempty:
            d["minItems"] = 1
        if self.unique:
            d["uniqueItems"] = True
        return self._with_doc(d)

    def type_text(self):
        inner = self.item.name if isinstance(self.item, (Table, Union)) and self.item.name \
            else self.item.type_text()
        return f"list of {inner}" + (" (non-empty)" if self.nonempty else "")


@dataclass(frozen=True)
class Table(Node):
    """A table with exactly these keys (in this order in messages and docs)."""

    fields: Mapping[str, Node] = field(default_factory=dict)
    name: str = ""          # its title in the reference (``[[links]]``, ``profile``)

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(k for k, n in self.fields.items() if n.default is REQUIRED)

    def keys(self, v: Any, where: str, error: type = ScenarioError) -> Mapping:
        """``v`` if it is a table with only these keys and every required one."""
        return val.table(v, where, tuple(self.fields), self.required, error=error)

    def read(self, v: Any, where: str, error: type = ScenarioError) -> dict:
        """The keys checked, every scalar validated, absent scalars at their defaults.

        Structured values (tables, lists, matrices) are returned as read, for the
        parser that knows their shape.
        """
        t = self.keys(v, where, error)
        out: dict[str, Any] = {}
        for k, node in self.fields.items():
            if k in t:
                out[k] = node.check(t[k], val.join(where, k), error) if node.scalar else t[k]
            elif node.default is not REQUIRED:
                out[k] = node.default
        return out

    def json(self):
        props = {}
        for k, n in self.fields.items():
            props[k] = n.json()
        d: dict = {"type": "object", "properties": props, "additionalProperties": False}
        if self.required:
            d["required"] = list(self.required)
        return self._with_doc(d)

    def type_text(self):
        return "table"


@dataclass(frozen=True)
class Union(Node):
    """A table whose ``tag`` key selects one of ``variants`` (``fallback``: the tag's default)."""

    tag: str = "kind"
    variants: Mapping[str, Table] = field(default_factory=dict)
    fallback: str | None = None
    name: str = ""
    ref: str = ""           # its name in the JSON Schema's ``$defs`` (written once there)

    def variant(self, v: Any, where: str, error: type = ScenarioError) -> tuple[str, Table]:
        """The tag's value and its table (the tag checked; the keys are not yet)."""
        val.table(v, where, error=error)
        if self.tag not in v and self.fallback is not None:
            return self.fallback, self.variants[self.fallback]
        tag = val.key(v, self.tag, where, val.choice, tuple(self.variants), error=error)
        return tag, self.variants[tag]

    def json(self):
        if self.ref:
            return self._with_doc({"$ref": f"#/$defs/{self.ref}"})
        return self.definition()

    def definition(self) -> dict:
        """The union's own schema (what a ``$ref`` to it points at)."""
        branches = []
        for tag, t in self.variants.items():
            cond: dict = {"properties": {self.tag: {"const": tag}}}
            if tag != self.fallback:
                cond["required"] = [self.tag]
            branches.append({"if": cond, "then": t.json()})
        tag_json: dict = {"enum": list(self.variants)}
        d: dict = {"type": "object", "properties": {self.tag: tag_json}, "allOf": branches}
        if self.fallback is None:
            d["required"] = [self.tag]
        return d

    def type_text(self):
        return f"table, by `{self.tag}`"


# --------------------------------------------------------------------------- the format

_D, _O, _R, _S = DesignParams, ObserverParams, RuntimeParams, Supervision
_TIME = "scenario seconds"


def _tagged(tag: str, value: str, doc: str, /, **fields: Node) -> Table:
    return Table(fields={tag: Const(value=value, doc=doc), **fields})


def _profile(top: bool) -> Union:
    clip = {"clip": Bool(doc="the formula may go below 0 and is clipped to 0 on purpose "
                             "(top table only: a sum clips its total)", default=False)} \
        if top else {}
    sinusoid = dict(
        offset=Num(doc="mean delay", default=0.0),
        amp=Num(doc="amplitude"),
        omega=Num(doc="angular frequency, rad per scenario second"),
        phase=Num(doc="phase, rad", default=0.0), **clip)
    return Union(tag="kind", name="profile" if top else "profile term",
                 ref="profile" if top else "profile_term", doc=(
        f"a delay tau(t) in {_TIME}, evaluated at the send time (`network`) or the "
        "release instant (`paper`)"), variants={
        "constant": _tagged("kind", "constant", "tau(t) = value", value=Num(doc="the delay"),
                            **clip),
        "sin": _tagged("kind", "sin", "offset + amp sin(omega t + phase)", **sinusoid),
        "cos": _tagged("kind", "cos", "offset + amp cos(omega t + phase)", **sinusoid),
        "sum": _tagged("kind", "sum", "the sum of the terms' raw values",
                       terms=Array(item=_TERM_REF, nonempty=True, doc="profile terms "
                                   "(any kind but with no `clip`)"), **clip),
        "trace": _tagged("kind", "trace", "piecewise-linear in CSV rows t,tau, held outside",
                         file=Str(doc="CSV path, relative to the scenario's directory"),
                         **clip),
    })


class _TermRef(Node):
    """A sum's term: any profile without ``clip`` (a recursive reference in JSON Schema)."""

    def json(self):
        return {"$ref": "#/$defs/profile_term"}

    def type_text(self):
        return "profile term"


_TERM_REF = _TermRef()
PROFILE = _profile(top=True)
PROFILE_TERM = _profile(top=False)

JITTER = Union(tag="dist", name="jitter", ref="jitter", doc=(
    f"random delay added to tau(send time), {_TIME}; the total is clipped at 0 "
    "(network semantics only)"), variants={
    d: _tagged("dist", d, what, scale=Num(rule="nonneg", doc="scale s"),
               **({"shape": Num(rule="positive", doc="tail shape")} if heavy else {}),
               cap=Num(rule="nonneg", doc="|jitter| <= cap", default=ABSENT))
    for d, what, heavy in (("uniform", "U(-s, s)", False), ("normal", "N(0, s^2)", False),
                           ("pareto", "s Lomax(shape) >= 0, heavy tail", True),
                           ("lognormal", "s LogNormal(0, shape) > 0, heavy tail", True))})

LOSS = Union(tag="model", name="loss", ref="loss", doc="message loss", variants={
    "bernoulli": _tagged("model", "bernoulli", "each message lost with probability p",
                         p=Num(rule="probability", doc="loss probability")),
    "gilbert": _tagged(
        "model", "gilbert", "Gilbert-Elliott: a two-state Markov chain per message",
        p_gb=Num(rule="probability", doc="good -> bad per message"),
        p_bg=Num(rule="probability", doc="bad -> good per message"),
        loss_good=Num(rule="probability", doc="loss probability in the good state",
                      default=0.0),
        loss_bad=Num(rule="probability", doc="loss probability in the bad state",
                     default=1.0)),
})

#: The keys of a ``[[links]]`` table.
LINK = Table(name="[[links]]", doc="one delayed message stream", fields={
    "kind": Choice(values=("obs", "act"), doc="obs: j's observer state to i; act: i's "
                   "actuation to its own plant"),
    "src": Int(minimum=0, doc="sender (0: the leader)"),
    "dst": Int(minimum=0, doc="receiver (an act link: src == dst)"),
    "profile": PROFILE,
    "semantics": Choice(values=("paper", "network"), default=ABSENT,
                        doc="the scenario's `semantics` when absent"),
    "ordering": Choice(values=("exact", "fifo"), default="exact",
                       doc="exact: each message at its own release, overtaking allowed; "
                           "fifo: never before the previous one (network semantics only)"),
    "jitter": dataclasses.replace(JITTER, default=ABSENT),
    "loss": dataclasses.replace(LOSS, default=ABSENT),
    "duplicate": Num(rule="probability", default=0.0,
                     doc="probability that a message is delivered twice (network only)"),
    "seed": Int(minimum=0, default=ABSENT,
                doc="the link's random stream; derived from the scenario seed and the "
                    "link's name when absent"),
    "queue_limit": Int(minimum=1, default=ABSENT,
                       doc="most messages held at once; sized from the largest delay and "
                           "the rate when absent"),
})

_LINK_NAMES = Array(item=Str(pattern=r"^(obs|act)/(0|[1-9][0-9]*)/(0|[1-9][0-9]*)$"),
                    nonempty=True, doc="link names kind/src/dst, e.g. \"obs/2/3\"")
_AGENT_IDS = dict(item=Int(minimum=0), nonempty=True, unique=True)
_TARGET = Str(pattern=r"^(agent(0|[1-9][0-9]*)|netem|router)$",
              doc="agent<i>, netem or router")
_DOWN = Num(rule="positive", default=2.0,
            doc=f"{_TIME} the offline simulation assumes it is away (a live run measures it)")


def _window(**fields: Node) -> dict:
    return dict(**fields, start=Num(rule="nonneg", doc=f"{_TIME}"),
                stop=Num(rule="nonneg", doc=f"{_TIME}, > start"))


FAULT = Union(tag="kind", name="[[faults]]", ref="fault", doc="one scheduled fault", variants={
    "kill": _tagged("kind", "kill", "SIGKILL the process; restarted per its policy",
                    target=_TARGET, at=Num(rule="nonneg", doc=_TIME), down=_DOWN),
    "hang": _tagged("kind", "hang", "SIGSTOP the process; the watchdog kills and restarts it",
                    target=_TARGET, at=Num(rule="nonneg", doc=_TIME), down=_DOWN),
    "outage": _tagged("kind", "outage", "everything on the links dropped in [start, stop)",
                      **_window(links=_LINK_NAMES)),
    "partition": _tagged(
        "kind", "partition", "the obs links between agents and others cut in [start, stop)",
        **_window(agents=Array(doc="agent ids", **_AGENT_IDS),
                  others=Array(doc="agent ids; every other agent (the leader included) when "
                                   "absent", default=ABSENT, **_AGENT_IDS))),
    "profile": _tagged("kind", "profile", "the links' delay becomes `profile` from `at` on",
                       links=_LINK_NAMES, at=Num(rule="nonneg", doc=_TIME), profile=PROFILE),
    "loss": _tagged("kind", "loss", "each message lost with probability p in [start, stop)",
                    **_window(links=_LINK_NAMES), p=Num(rule="probability",
                                                        doc="loss probability")),
})

DISTURBANCE = Table(name="disturbance", default=ABSENT, doc=(
    "v(t) = sum_k vector_k sin(omega_k t + phase_k) on [start, stop), added to the plant"),
    fields={
        "start": Num(rule="nonneg", default=0.0, doc=_TIME),
        "stop": Num(default=float("inf"), doc=f"{_TIME}, > start (absent: never)"),
        "terms": Array(nonempty=True, doc="the sinusoids", item=Table(name="term", fields={
            "vector": Vector(doc="direction, the follower's state size"),
            "omega": Num(rule="nonneg", doc="rad per scenario second"),
            "phase": Num(default=0.0, doc="rad")})),
    })

_PLANT = dict(A=Matrix(doc="state matrix, square"),
              B=Matrix(doc="input matrix, as many rows as A"))
_FOLLOWER_HET = Table(name="[[followers]]", fields={
    "id": Int(minimum=1, doc="the follower's id (0 is the leader)"),
    **_PLANT, "C": Matrix(doc="output matrix, leader.C's rows by the size of A"),
    "x0": Vector(doc="initial state, the size of A"), "disturbance": DISTURBANCE})
_FOLLOWER_HOM = Table(name="[[followers]]", fields={
    "id": _FOLLOWER_HET.fields["id"], "x0": Vector(doc="initial state, the size of plant.A"),
    "disturbance": DISTURBANCE})

EDGE = Table(name="edge", fields={
    "src": Int(minimum=0, doc="sender (0: the leader)"),
    "dst": Int(minimum=0, doc="receiver, a follower"),
    "weight": Num(rule="positive", default=1.0, doc="a_ij")})

DESIGN = Table(name="[design]", default={}, doc="the LMI design (docs/design.md)", fields={
    "algorithm": Choice(values=(1, 2), default=_D.algorithm, doc="Algorithm 1 or 2"),
    "tau_bar": Num(rule="nonneg", default=_D.tau_bar, doc="input delay bound of the LMIs"),
    "tau_hat": Num(rule="nonneg", default=_D.tau_hat, doc="bound on d tau_u / dt"),
    "delta": Num(rule="positive", default=_D.delta, doc="decay rate"),
    "varepsilon": Num(rule="positive", default=_D.varepsilon,
                      doc="descriptor scalar, P3 = varepsilon P2"),
    "chi": Num(rule="positive", default=_D.chi, doc="Algorithm 2's chi (required there)"),
    "solver": Choice(values=("CLARABEL", "SCS"), default=_D.solver, doc="the SDP solver"),
    "least_squares": Bool(default=_D.least_squares,
                          doc="accept a least-squares solution of the regulator equations"),
})

OBSERVER = Table(name="[observer]", default={}, fields={
    "epsilon": Num(rule="positive", default=_O.epsilon, doc="observer gain")})

SUPERVISION = Table(name="[runtime.supervision]", default={},
                    doc="how the launcher restarts a process that exits (docs/faults.md)",
                    fields={
    **{k: Choice(values=("never", "on-failure", "always"), default=getattr(_S, k),
                 doc=f"restart policy of the {k}") for k in ("agents", "netem", "router",
                                                              "monitor")},
    "limit": Int(minimum=0, default=_S.limit, doc="restarts per process before giving up"),
    "backoff": Num(rule="positive", default=_S.backoff,
                   doc="wall seconds before the first restart, doubled each time"),
    "backoff_max": Num(rule="positive", default=_S.backoff_max,
                       doc="longest back-off, wall seconds, >= backoff"),
    "window": Num(rule="positive", default=_S.window,
                  doc="wall seconds after which a restart no longer counts (absent: never)"),
    "watchdog": Num(rule="nonneg", default=_S.watchdog,
                    doc="wall seconds without a heartbeat before a process is hung (0: off)"),
    "startup_timeout": Num(rule="positive", default=_S.startup_timeout,
                           doc="wall seconds a restarted process has to reach running"),
})

RUNTIME = Table(name="[runtime]", default={}, fields={
    "duration": Num(rule="positive", default=_R.duration, doc=f"the run, {_TIME}"),
    "tick_hz": Num(rule="positive", default=_R.tick_hz, doc="agent ticks per scenario second"),
    "publish_hz": Num(rule="positive", default=_R.publish_hz,
                      doc="messages per scenario second; divides tick_hz"),
    "phases": Array(item=Num(rule="nonneg"), default=ABSENT,
                    doc="phase boundaries of the RMS table, increasing (absent: [0, duration])"),
    "checkpoint_period": Num(rule="positive", default=_R.checkpoint_period,
                             doc=f"{_TIME} between an agent's checkpoints"),
    "max_age": Num(rule="positive", default=_R.max_age,
                   doc=f"{_TIME} after which a held sample is stale (absent: per link, its "
                       "largest delay plus 1 s)"),
    "supervision": SUPERVISION,
    "publication": Choice(values=("aligned", "staggered"), default="aligned",
                          doc="aligned: every agent publishes on the ticks k % publish_every == 0; "
                              "staggered: agent i on the ticks k % publish_every == i % "
                              "publish_every (the agents' work spread over the period)"),
})

_COMMON = {
    "format": Const(value="mas-scenario", doc="always \"mas-scenario\""),
    "version": Const(value=1, doc="the format's version"),
    "name": Str(forbidden="/*", doc="the run's name (run directories, keys)"),
    "mode": Choice(values=("heterogeneous", "homogeneous"), default="heterogeneous",
                   doc="homogeneous: one shared [plant] and leader.x0 only"),
    "seed": Int(minimum=0, default=0, doc="seeds every link's random stream"),
    "semantics": Choice(values=("paper", "network"), default="network",
                        doc="the links' default delay semantics (docs/netem.md)"),
}
_LATER = {
    "graph": Table(name="[graph]", fields={"edges": Array(
        item=EDGE, nonempty=True, doc="src -> dst: dst receives src's observer state")}),
    "links": Array(item=LINK, doc="one per graph edge (obs) and per follower (act)"),
    "design": DESIGN,
    "observer": OBSERVER,
    "runtime": RUNTIME,
    "faults": Array(item=FAULT, default=(), doc="the fault schedule (docs/faults.md)"),
}
_LEADER_HET = Table(name="[leader]", fields={
    "A": Matrix(doc="A0, square"), "C": Matrix(doc="C0, as many columns as A0"),
    "x0": Vector(doc="initial state, the size of A0")})
_LEADER_HOM = Table(name="[leader]", fields={"x0": Vector(doc="initial state, the size of "
                                                              "plant.A")})

#: The whole file, by ``mode``.
SCENARIO = Union(tag="mode", fallback="heterogeneous", name="scenario", variants={
    "heterogeneous": Table(name="scenario", fields={
        **_COMMON, "leader": _LEADER_HET,
        "followers": Array(item=_FOLLOWER_HET, nonempty=True, doc="the followers"),
        **_LATER}),
    "homogeneous": Table(name="scenario", fields={
        **_COMMON, "leader": _LEADER_HOM,
        "plant": Table(name="[plant]", fields=_PLANT, doc="the plant every follower shares"),
        "followers": Array(item=_FOLLOWER_HOM, nonempty=True, doc="the followers"),
        **_LATER}),
})


# --------------------------------------------------------------------------- outputs

_UNIONS = (PROFILE, PROFILE_TERM, JITTER, LOSS, FAULT)


def json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a scenario file.

    The file's keys depend on ``mode``: ``leader``, ``followers`` and ``plant`` are
    given per mode in an ``if``/``then``/``else``, every other key once.
    """
    het, hom = SCENARIO.variants["heterogeneous"], SCENARIO.variants["homogeneous"]
    per_mode = ("leader", "followers", "plant")
    props: dict[str, Any] = {k: n.json() for k, n in het.fields.items() if k not in per_mode}
    props.update({k: True for k in per_mode})
    required = [k for k in het.required]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID,
        "title": "mas-delay scenario",
        "description": "A run description of mas-delay (docs/scenario.md), format "
                       "\"mas-scenario\" version 1.",
        "type": "object", "properties": props, "additionalProperties": False,
        "required": required,
        "if": {"properties": {"mode": {"const": "homogeneous"}}, "required": ["mode"]},
        "then": {"properties": {k: hom.fields[k].json() for k in per_mode},
                 "required": ["plant"]},
        "else": {"properties": {"leader": het.fields["leader"].json(),
                                "followers": het.fields["followers"].json(), "plant": False}},
        "$defs": {u.ref: u.definition() for u in _UNIONS},
    }


def json_text() -> str:
    """:func:`json_schema` as the shipped file's text."""
    return json.dumps(json_schema(), indent=1) + "\n"


def _default_text(n: Node) -> str:
    if n.default is REQUIRED:
        return "required"
    if n.default is None or n.default == {}:
        return "-"
    if isinstance(n.default, float) and n.default == float("inf"):
        return "inf"
    if n.default == ():
        return "[]"
    return f"`{json.dumps(n.default)}`"


_Row = tuple[str, str, str, str]


def _rows(node: Node, path: str, when: str, out: dict[_Row, list[str]], done: set) -> None:
    """Every key below ``node``, at ``path``, present ``when`` (a tag's value)."""
    if isinstance(node, Array) and isinstance(node.item, (Table, Union)):
        _rows(node.item, f"{path}[]", when, out, done)
    elif isinstance(node, Union):
        if node.ref and node.ref in done:
            return
        done.add(node.ref)
        tags = "<br>".join(f"{t}: {v.fields[node.tag].doc}" for t, v in node.variants.items())
        tag_row = (f"{path}.{node.tag}", " \\| ".join(f'"{t}"' for t in node.variants),
                   f'`"{node.fallback}"`' if node.fallback else "required", tags)
        out.setdefault(tag_row, []).append(when)
        for tag, t in node.variants.items():
            sub = {k: n for k, n in t.fields.items() if k != node.tag}
            _rows(Table(fields=sub), path, f'{node.tag} = "{tag}"', out, done)
    elif isinstance(node, Table):
        for k, n in node.fields.items():
            p = f"{path}.{k}" if path else k
            if isinstance(n, Union) and n.ref in done:
                text = f"{n.name}, as above"
            elif isinstance(n, Array) and isinstance(n.item, Union) and n.item.ref in done:
                text = f"list of {n.item.name}, as above"
            else:
                text = n.type_text()
            out.setdefault((p, text, _default_text(n), n.doc), []).append(when)
            _rows(n, p, when, out, done)


def _when(whens: list[str]) -> str:
    tags = sorted(set(whens), key=whens.index)
    if "" in tags:
        return ""
    key = tags[0].split(" = ")[0]
    return f"{key} = " + ", ".join(w.split(" = ", 1)[1] for w in tags)


def reference() -> str:
    """The field reference of docs/scenario.md (markdown): one row per key.

    ``when`` names the tag a key belongs to (the file's ``mode``, a profile's or a
    fault's ``kind``, a jitter's ``dist``, a loss's ``model``); empty: always.
    """
    per_mode: dict[str, dict[_Row, list[str]]] = {}
    for mode, table in SCENARIO.variants.items():
        per_mode[mode] = {}
        _rows(table, "", "", per_mode[mode], set())
    order: dict[_Row, None] = {}
    for rows in per_mode.values():
        order.update(dict.fromkeys(rows))
    lines = ["| key | when | type | default | meaning |", "|---|---|---|---|---|"]
    for row in order:
        modes = [m for m, rows in per_mode.items() if row in rows]
        whens = per_mode[modes[0]][row]
        when = _when(whens) if len(modes) == len(per_mode) else f'mode = "{modes[0]}"'
        p, t, d, doc = row
        lines.append(f"| `{p}` | {when} | {t} | {d} | {doc.replace('|', chr(92) + '|')} |")
    return "\n".join(lines) + "\n"
