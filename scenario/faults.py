"""The scenario's fault schedule: ``[[faults]]`` tables parsed into frozen records (pure).

A scenario may list faults, each at scenario times (seconds since the epoch)::

    [[faults]]
    kind = "kill"          # SIGKILL a process; the supervisor restarts it per its policy
    target = "agent3"      # agent<i> | netem | router
    at = 120.0
    down = 2.0             # optional: scenario seconds until it is back, for `agentd simulate`
                           # (a live run measures it; default DEFAULT_DOWN)

    [[faults]]
    kind = "outage"        # everything on the links is dropped for [start, stop)
    links = ["obs/2/3"]    # link names (kind/src/dst)
    start = 100.0
    stop = 130.0

    [[faults]]
    kind = "partition"     # the obs links between `agents` and `others` are cut for [start, stop)
    agents = [3, 4]
    others = [2]           # optional: default every other agent (the leader 0 included)
    start = 150.0
    stop = 180.0

    [[faults]]
    kind = "profile"       # the link's delay becomes `profile` from `at` on
    links = ["obs/0/1"]
    at = 250.0
    profile = { kind = "constant", value = 8.0 }   # as in [[links]] (scenario.profiles)

    [[faults]]
    kind = "loss"          # a loss burst: each message lost with probability p in [start, stop)
    links = ["obs/1/2"]
    start = 300.0
    stop = 310.0
    p = 0.5

What a network fault does to a message (the same rule in netem and in the
offline simulation, :func:`dropped`): a message is dropped when the link is
cut at its *send* time or at its *release* time, i.e. a message never enters
a cut link, and what was in flight when the cut began never leaves it.  On a
``paper`` link the release instants are the link's grid; a sample sent during
the outage is never kept, so after the outage the receiver's samples resume
once ``t - tau(t)`` has passed the outage's end (the link's pipeline refills).
A loss burst draws per message at its send time, from a seeded stream of the
link apart from its own loss stream (:func:`netem.faultplan.burst_stream`).  A
profile change makes the link's delay piecewise: the old profile
before ``at``, the new one from ``at`` on, evaluated where the link's
semantics evaluates it (send time for ``network``, release time for
``paper``).

A ``kill`` of ``netem`` in the offline simulation: at ``at`` netem loses
everything it holds (counted as ``lost_in_restart``), accepts nothing until
``at + down`` and then starts empty, as a restarted netem does; a ``kill`` of
``router``: every link is cut for ``[at, at + down)`` and netem keeps what it
holds.  A live run measures when a killed process was really away;
:func:`with_executed` puts those times into the schedule.

Every error is one :class:`~mascore.errors.ConfigError` line naming the field,
e.g. ``faults[2].target: expected agent<i>, netem or router, got 'agnet3'``.
"""

from __future__ import annotations

import math
import pathlib
import re
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from mascore import validators as val
from mascore.errors import ConfigError
from scenario import schema as S
from scenario.profiles import Profile, parse_profile

__all__ = ["Fault", "FaultKind", "KINDS", "kind_of", "FAULT_KINDS", "PROCESS_TARGETS", "DEFAULT_DOWN", "parse_faults",
           "parse_fault", "check_faults", "check_fault", "link_cuts", "dropped", "profile_changes",
           "process_kills", "fault_label", "network_faults", "with_executed", "EXECUTED_KEYS"]

PROCESS_TARGETS = ("netem", "router")
#: Scenario seconds a killed process is assumed to be away in `agentd simulate`
#: when its fault gives no ``down`` (a live run measures the real outage).
DEFAULT_DOWN = 2.0

_AGENT = re.compile(r"agent(0|[1-9][0-9]*)")
_LINK = re.compile(r"(obs|act)/(0|[1-9][0-9]*)/(0|[1-9][0-9]*)")


@dataclass(frozen=True)
class Fault:
    """One scheduled fault (scenario seconds).

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    start, stop : float
        The window (``kill`` and ``profile``: ``start = at``, ``stop = inf``
        for ``profile``, ``at + down`` for ``kill``).
    target : str
        ``kill``: ``agent<i>``, ``netem`` or ``router``; else ``""``.
    links : tuple of str
        ``outage``, ``profile``, ``loss``: the link names; ``partition``: the
        links it cuts (filled by :func:`check_faults` from the scenario's links).
    agents, others : tuple of int
        ``partition`` only (``others`` empty: every agent not in ``agents``).
    profile : Profile or None
        ``profile`` only.
    p : float
        ``loss`` only: the loss probability within the burst.
    down : float
        ``kill`` only: scenario seconds the simulation assumes it is away.
    index : int
        Position in the scenario's ``[[faults]]`` (stable name: ``fault_label``).
    hosts : tuple of str
        ``kill`` of ``netem`` or ``router`` only: the roles the killed process
        carried, when more than its target (on one host netem is the run's
        Zenoh router: ``("netem", "router")``, from the executed record).
        Empty: just the target (:attr:`roles`).
    router_stop : float or None
        A kill that takes the router down: when the router accepted sessions
        again (the executed record's ``router_back``), which ends the cut of
        every link and the monitor's blindness; None: ``stop``.
    restored : float or None
        A kill of an agent: the scenario time of the checkpoint the restarted
        agent restored (the executed record's ``restored``); None: its last
        checkpoint before ``start``, the rule when nothing was measured.
    cause : str
        ``""`` for the scenario's own kills; ``hang`` for its ``hang`` faults
        (kind ``kill``: SIGSTOP at ``start``, ended by the watchdog's kill);
        ``crash`` or ``hang`` with ``index`` past the scenario's faults for an
        outage of a process that nobody planned, which the supervisor saw and
        recorded (:func:`with_executed`): all are replayed as a kill.
    """

    kind: str
    start: float
    stop: float
    target: str = ""
    links: tuple[str, ...] = ()
    agents: tuple[int, ...] = ()
    others: tuple[int, ...] = ()
    profile: Profile | None = None
    p: float = 0.0
    down: float = 0.0
    index: int = 0
    hosts: tuple[str, ...] = ()
    router_stop: float | None = None
    cause: str = ""
    restored: float | None = None

    @property
    def router_window(self) -> tuple[float, float] | None:
        """``(start, stop)`` of the router's absence, for a kill that takes it down."""
        if self.kind != "kill" or "router" not in self.roles:
            return None
        return (self.start, self.stop if self.router_stop is None else self.router_stop)

    @property
    def roles(self) -> tuple[str, ...]:
        """What the kill takes down: ``hosts``, or the target alone."""
        return self.hosts or (self.target,)

    @property
    def at(self) -> float:
        return self.start

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop

    def to_table(self) -> dict:
        """The fault as a ``[[faults]]`` table (its kind's :meth:`FaultKind.table`)."""
        return kind_of(self).table(self)


def fault_label(f: Fault) -> str:
    """A short name, e.g. ``kill agent3 @120`` or ``outage obs/2/3 [100, 130)``."""
    return kind_of(f).label(f)


def _time(t: Mapping, key: str, where: str) -> float:
    return float(val.key(t, key, where, val.nonnegative))


def _links(t: Mapping, where: str) -> tuple[str, ...]:
    arr = val.array(t["links"], val.join(where, "links"), nonempty=True,
                    what="a non-empty list of link names such as \"obs/2/3\"")
    out = []
    for k, name in enumerate(arr):
        w = f"{where}.links[{k}]"
        if not isinstance(name, str) or not _LINK.fullmatch(name):
            raise val.fail(w, f"expected a link name kind/src/dst such as \"obs/2/3\", "
                              f"got {val.shown(name)}")
        out.append(name)
    return tuple(out)


def _agents(t: Mapping, key: str, where: str) -> tuple[int, ...]:
    arr = val.array(t[key], val.join(where, key), nonempty=True,
                    what="a non-empty list of agent ids")
    ids = tuple(val.integer(a, f"{where}.{key}[{k}]", minimum=0) for k, a in enumerate(arr))
    if len(set(ids)) != len(ids):
        raise val.fail(val.join(where, key), f"lists an agent twice: {list(ids)}")
    return ids


# --------------------------------------------------------------------------- the kinds


class FaultKind:
    """One kind of fault: its keys, parsing, table, label and check, and who applies it.

    A new kind is one subclass registered in :data:`KINDS`, and its keys in
    :data:`scenario.schema.FAULT`: the scenario parser, the
    checks, the labels, netem's admin, its scheduler (``applies == "netem"``), the
    supervisor (``applies == "supervisor"``, with its ``signal``) and the simulation all
    take it from here.
    """

    name = ""
    #: ``netem`` (applied by netem's scheduler, live and offline) or ``supervisor`` (a
    #: process fault: the supervisor signals the target; the simulation replays a kill)
    applies = "netem"
    #: the supervisor's signal (process faults)
    signal = ""
    #: netem drops what crosses its links in ``[start, stop)`` (with probability ``p``)
    cuts = False

    def parse(self, t: Mapping, where: str, index: int, base_dir) -> Fault:
        raise NotImplementedError

    def table(self, f: Fault) -> dict:
        d: dict[str, Any] = {"kind": self.name, "links": list(f.links), "start": f.start,
                             "stop": f.stop}
        return d

    def label(self, f: Fault) -> str:
        return f"{self.name} {','.join(f.links)} [{f.start:g}, {f.stop:g})"

    def check(self, f: Fault, names: tuple, ids: set, where: str) -> Fault:
        known = set(names)
        for k, name in enumerate(f.links):
            if name not in known:
                raise val.fail(f"{where}.links[{k}]", f"{name} is not a link of the scenario")
        return f

    def _window(self, t: Mapping, where: str) -> tuple[float, float]:
        start, stop = _time(t, "start", where), _time(t, "stop", where)
        if stop <= start:
            raise val.fail(f"{where}.stop", f"must be > start ({start:g}), got {stop:g}")
        return start, stop


class KillKind(FaultKind):
    """``kill``: SIGKILL the target's process group at ``at``; it is restarted per its policy."""

    name = "kill"
    applies = "supervisor"
    signal = "KILL"
    cause = ""

    def parse(self, t, where, index, base_dir):
        target = t["target"]
        if not isinstance(target, str) or not (
                target in PROCESS_TARGETS or _AGENT.fullmatch(target)):
            raise val.fail(f"{where}.target", "expected agent<i>, netem or router, got "
                                              f"{val.shown(target)}")
        at = _time(t, "at", where)
        down = float(val.key(t, "down", where, val.positive, default=DEFAULT_DOWN))
        return Fault("kill", at, at + down, target=target, down=down, index=index,
                     cause=self.cause)

    def table(self, f):
        return {"kind": self.name, "target": f.target, "at": f.start, "down": f.down}

    def label(self, f):
        return f"{f.cause or self.name} {f.target} @{f.start:g}"

    def check(self, f, names, ids, where):
        if f.target.startswith("agent"):
            i = int(f.target[5:])
            if i not in ids:
                raise val.fail(f"{where}.target", f"agent {i} is not in the scenario "
                                                  f"(agents {', '.join(map(str, sorted(ids)))})")
        return f


class HangKind(KillKind):
    """``hang``: SIGSTOP at ``at``, never continued: the supervisor's watchdog kills the
    process and it is restarted; offline (and in the faults record) it is a kill with
    :attr:`Fault.cause` ``hang``."""

    name = "hang"
    signal = "STOP"
    cause = "hang"


class OutageKind(FaultKind):
    """``outage``: everything on the links is dropped for ``[start, stop)``."""

    name = "outage"
    cuts = True

    def parse(self, t, where, index, base_dir):
        start, stop = self._window(t, where)
        return Fault(self.name, start, stop, links=_links(t, where), p=1.0, index=index)


class LossKind(FaultKind):
    """``loss``: a burst, each message on the links lost with probability ``p``."""

    name = "loss"
    cuts = True

    def parse(self, t, where, index, base_dir):
        start, stop = self._window(t, where)
        p = float(val.key(t, "p", where, val.probability))
        return Fault(self.name, start, stop, links=_links(t, where), p=p, index=index)

    def table(self, f):
        return {**super().table(f), "p": f.p}


class PartitionKind(FaultKind):
    """``partition``: every obs link between ``agents`` and ``others`` is cut."""

    name = "partition"
    cuts = True

    def parse(self, t, where, index, base_dir):
        start, stop = self._window(t, where)
        agents = _agents(t, "agents", where)
        others = _agents(t, "others", where) if "others" in t else ()
        both = sorted(set(agents) & set(others))
        if both:
            raise val.fail(f"{where}.others", f"agent(s) {both} also in agents")
        return Fault(self.name, start, stop, agents=agents, others=others, index=index)

    def table(self, f):
        d = {"kind": self.name, "agents": list(f.agents), "start": f.start, "stop": f.stop}
        if f.others:
            d["others"] = list(f.others)
        return d

    def label(self, f):
        return f"{self.name} {','.join(map(str, f.agents))} [{f.start:g}, {f.stop:g})"

    def check(self, f, names, ids, where):
        for key, group in (("agents", f.agents), ("others", f.others)):
            bad = sorted(set(group) - ids)
            if bad:
                raise val.fail(f"{where}.{key}", f"agent(s) {bad} not in the scenario")
        a = set(f.agents)
        b = set(f.others) if f.others else ids - a
        cut = tuple(n for n in names if _obs_between(n, a, b))
        if not cut:
            raise val.fail(where, "the partition cuts no link (no obs link between "
                                  f"{sorted(a)} and {sorted(b)})")
        return Fault(f.kind, f.start, f.stop, links=cut, agents=f.agents, others=f.others,
                     p=1.0, index=f.index)


class ProfileKind(FaultKind):
    """``profile``: the links' delay becomes ``profile`` from ``at`` on."""

    name = "profile"

    def parse(self, t, where, index, base_dir):
        at = _time(t, "at", where)
        prof = parse_profile(t["profile"], base_dir=base_dir, where=f"{where}.profile")
        return Fault(self.name, at, math.inf, links=_links(t, where), profile=prof, index=index)

    def table(self, f):
        return {"kind": self.name, "links": list(f.links), "at": f.start,
                "profile": f.profile.to_table()}

    def label(self, f):
        return f"{self.name} {','.join(f.links)} @{f.start:g}"


#: Every fault kind, by the name a scenario gives it.
KINDS: dict[str, FaultKind] = {k.name: k for k in (
    KillKind(), HangKind(), OutageKind(), PartitionKind(), ProfileKind(), LossKind())}
FAULT_KINDS = tuple(KINDS)


def kind_of(f: Fault) -> FaultKind:
    """The kind of a parsed fault (a ``hang`` is kind ``kill`` with cause ``hang``)."""
    return KINDS["hang"] if f.kind == "kill" and f.cause == "hang" else KINDS[f.kind]


def _parse_one(t: Any, where: str, index: int, base_dir: pathlib.Path | None) -> Fault:
    t = val.table(t, where)
    kind = KINDS[val.key(t, "kind", where, val.choice, tuple(KINDS))]
    S.FAULT.variants[kind.name].keys(t, where, ConfigError)
    return kind.parse(t, where, index, base_dir)


def parse_faults(tables: Any, *, base_dir: pathlib.Path | None = None,
                 where: str = "faults") -> tuple[Fault, ...]:
    """Parse the ``[[faults]]`` array (absent: pass ``()``); one-line ConfigError."""
    arr = val.array(tables, where, what="an array of tables ([[faults]])")
    return tuple(_parse_one(t, f"{where}[{k}]", k, base_dir) for k, t in enumerate(arr))


def parse_fault(table: Any, *, index: int = 0, base_dir: pathlib.Path | None = None,
                where: str = "fault") -> Fault:
    """Parse one fault table (as one ``[[faults]]`` entry), errors naming ``where.<key>``."""
    return _parse_one(table, where, index, base_dir)


def check_faults(faults: Iterable[Fault], link_names: Iterable[str], agents: Iterable[int],
                 *, where: str = "faults") -> tuple[Fault, ...]:
    """Check faults against the scenario's links and agents; fill a partition's links.

    A partition cuts every ``obs`` link whose one end is in ``agents`` and the
    other in ``others`` (default: every other agent), both directions; act
    links are within an agent and are not cut.
    """
    names = tuple(link_names)
    ids = set(agents)
    return tuple(check_fault(f, names, ids, where=f"{where}[{f.index}]") for f in faults)


def check_fault(f: Fault, link_names: Iterable[str], agents: Iterable[int], *,
                where: str = "fault") -> Fault:
    """:func:`check_faults` of one fault, errors naming ``where.<key>``."""
    return kind_of(f).check(f, tuple(link_names), set(agents), where)


def _obs_between(name: str, a: set[int], b: set[int]) -> bool:
    kind, src, dst = name.split("/")
    s, d = int(src), int(dst)
    return kind == "obs" and ((s in a and d in b) or (s in b and d in a))


# --------------------------------------------------------------------------- queries


def link_cuts(faults: Iterable[Fault], link: str) -> tuple[tuple[float, float, float], ...]:
    """``(start, stop, p)`` of every outage, partition and loss burst on ``link``."""
    return tuple((f.start, f.stop, f.p) for f in faults
                 if kind_of(f).cuts and link in f.links)


def dropped(cuts: Iterable[tuple[float, float, float]], t_send: float, t_release: float,
            u: float) -> bool:
    """Is a message sent at ``t_send`` and due at ``t_release`` dropped by the cuts?

    ``u`` is the message's uniform draw in [0, 1) for loss bursts (drawn at send time).
    """
    for a, b, p in cuts:
        if p >= 1.0:
            if a <= t_send < b or a <= t_release < b:
                return True
        elif a <= t_send < b and u < p:
            return True
    return False


def profile_changes(faults: Iterable[Fault], link: str) -> tuple[tuple[float, Profile], ...]:
    """``(at, profile)`` of the link's profile changes, in time order."""
    return tuple(sorted(((f.start, f.profile) for f in faults
                         if f.profile is not None and link in f.links), key=lambda c: c[0]))


def process_kills(faults: Iterable[Fault]) -> tuple[Fault, ...]:
    """The process faults (kills and hangs: outages of a process) in time order."""
    return tuple(sorted((f for f in faults if kind_of(f).applies == "supervisor"),
                        key=lambda f: f.start))


def network_faults(faults: Iterable[Fault]) -> tuple[Fault, ...]:
    """The faults netem applies itself in a live run (all but the process faults)."""
    return tuple(f for f in faults if kind_of(f).applies == "netem")


#: The keys of one record of :func:`with_executed` (all required; optional: ``hosts``,
#: ``router_back``, ``restored`` for an agent's restored checkpoint, and ``cause`` for an
#: unplanned outage, whose ``index`` is null).
EXECUTED_KEYS = ("index", "kind", "target", "at", "back")
#: The causes of an unplanned outage of a process (the supervisor's record).
UNPLANNED_CAUSES = ("crash", "hang")


def with_executed(faults: Iterable[Fault], executed: Any, *,
                  where: str = "executed") -> tuple[Fault, ...]:
    """The faults with the measured times of the kills a supervisor executed.

    Parameters
    ----------
    faults : iterable of Fault
        The scenario's faults (their ``index`` is their position).
    executed : list of dict
        One record per executed kill: ``{"index", "kind", "target", "at",
        "back"}``: the fault's index, kind (``kill``) and target as in the
        scenario (checked, so that a record of another scenario is refused),
        the scenario time it was killed (``at``) and the scenario time it was
        back (``back``; null: it never came back); optionally, for an agent, the
        time of the checkpoint it restored (``restored``).  A record with ``"index":
        null`` and a ``cause`` (``crash`` or ``hang``) is an outage nobody
        planned: it is added as one more kill of its target (index after the
        scenario's faults, :attr:`Fault.cause` set).
    where : str
        The field path in errors (e.g. the file name).

    Returns
    -------
    tuple of Fault
        The same faults, each executed kill with ``at`` and ``down = back -
        at`` (``inf`` when it never came back); kills without a record keep
        their scheduled times.

    Raises
    ------
    ConfigError
        One line naming the record's field, e.g.
        ``executed[0].target: fault 2 is a kill of agent3, got 'netem'``.
    """
    fs = tuple(faults)
    by_index = {f.index: f for f in fs}
    arr = val.array(executed, where, what="a list of {index, kind, target, at, back} records")
    done: dict[int, Fault] = {}
    extra: list[Fault] = []
    for k, rec in enumerate(arr):
        w = f"{where}[{k}]"
        val.table(rec, w, EXECUTED_KEYS + ("hosts", "router_back", "cause", "restored"),
                  EXECUTED_KEYS)
        if rec["index"] is None:
            extra.append(_unplanned(rec, w, len(fs) + len(extra)))
            continue
        if "cause" in rec:
            raise val.fail(f"{w}.cause", "only for an unplanned outage (index null)")
        i = val.integer(rec["index"], f"{w}.index", minimum=0)
        f = by_index.get(i)
        if f is None:
            raise val.fail(f"{w}.index", f"no fault {i} in the scenario ({len(fs)} faults)")
        if i in done:
            raise val.fail(f"{w}.index", f"fault {i} is listed twice")
        if rec["kind"] != f.kind:
            raise val.fail(f"{w}.kind", f"fault {i} is a {f.kind}, got {val.shown(rec['kind'])}")
        if f.kind != "kill":
            raise val.fail(f"{w}.kind", f"only kill faults are executed by the supervisor "
                                        f"(fault {i} is a {f.kind})")
        if rec["target"] != f.target:
            raise val.fail(f"{w}.target", f"fault {i} is a kill of {f.target}, got "
                                          f"{val.shown(rec['target'])}")
        done[i] = _executed(rec, w, f, f"fault {i}")
    return tuple(done.get(f.index, f) for f in fs) + tuple(extra)


def _unplanned(rec: Mapping, w: str, index: int) -> Fault:
    """An outage nobody planned (``index`` null), as one more kill of its target."""
    cause = val.choice(rec.get("cause"), f"{w}.cause", UNPLANNED_CAUSES)
    if rec["kind"] != "kill":
        raise val.fail(f"{w}.kind", f"an unplanned outage is a kill, got {val.shown(rec['kind'])}")
    target = rec["target"]
    if not isinstance(target, str) or not (_AGENT.fullmatch(target) or
                                           target in PROCESS_TARGETS):
        raise val.fail(f"{w}.target", f"expected agent<i>, netem or router, got "
                                      f"{val.shown(target)}")
    kill = Fault("kill", 0.0, 0.0, target=target, index=index, cause=cause)
    return _executed(rec, w, kill, "this outage")


def _executed(rec: Mapping, w: str, f: Fault, what: str) -> Fault:
    """The kill ``f`` with the measured window of its record (``at``, ``back``, ``hosts``,
    ``router_back``)."""
    at = val.nonnegative(rec["at"], f"{w}.at")
    if rec["back"] is None:
        down = math.inf
    else:
        back = val.number(rec["back"], f"{w}.back")
        if not back > at:
            raise val.fail(f"{w}.back", f"must be > at ({at:g}) or null, got {back:g}")
        down = back - at
    hosts = _hosts(rec, f, w) if "hosts" in rec else f.hosts
    router_stop = None
    if rec.get("router_back") is not None:
        if "router" not in (hosts or (f.target,)):
            raise val.fail(f"{w}.router_back", f"{what} does not take the router down")
        router_stop = val.number(rec["router_back"], f"{w}.router_back")
        if not at < router_stop <= at + down:
            raise val.fail(f"{w}.router_back", f"must be in (at, back], got {router_stop:g}")
    restored = None
    if rec.get("restored") is not None:
        if not _AGENT.fullmatch(f.target):
            raise val.fail(f"{w}.restored", f"only for a kill of an agent, not {f.target}")
        restored = val.nonnegative(rec["restored"], f"{w}.restored")
        if not restored <= at:
            raise val.fail(f"{w}.restored", f"must be <= at ({at:g}): a checkpoint from before "
                                            f"the outage, got {restored:g}")
    return Fault("kill", at, at + down, target=f.target, down=down, index=f.index, hosts=hosts,
                 router_stop=router_stop, cause=f.cause, restored=restored)


def _hosts(rec: Mapping, f: Fault, where: str) -> tuple[str, ...]:
    w = f"{where}.hosts"
    arr = val.array(rec["hosts"], w, what="a list of the roles the process carried")
    hosts = tuple(arr)
    if f.target not in PROCESS_TARGETS:
        raise val.fail(w, f"only for a kill of netem or the router (fault {f.index} kills "
                          f"{f.target})")
    if f.target not in hosts or not set(hosts) <= set(PROCESS_TARGETS) or \
            len(set(hosts)) != len(hosts):
        raise val.fail(w, f"expected {f.target} and optionally the other of "
                          f"{', '.join(PROCESS_TARGETS)}, got {val.shown(list(hosts))}")
    return hosts
