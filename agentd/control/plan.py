"""A run, declared: every process with its argv, restart policy, readiness, stop order and
watchdog, and the run's ports and paths.

The plan is data, built once from the scenario and the launcher's options
(:func:`agentd.control.launch.build_plan`), printed by ``agentd launch --plan``
(JSON, nothing started) and executed by :class:`agentd.control.supervisor.Supervisor`.
Several machines run their share of the same plan (``--roles``).

Adding a process kind to a run is one :class:`ProcessSpec` in ``build_plan``
plus its command line: the supervisor, the stop order, the events, the faults
record and the pids file know it from its spec (docs/faults.md, "The run plan").
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

__all__ = ["RestartPolicy", "ProcessSpec", "ScheduledFault", "RunPlan", "RESTART_MODES",
           "STAGES", "TERM_LADDER"]

#: ``never``: an exit ends the run; ``on-failure``: restarted unless it exited with code 0;
#: ``always``: restarted whatever its exit.
RESTART_MODES = ("never", "on-failure", "always")

#: When a process starts, in this order: ``router`` (the run's Zenoh router, or netem
#: being it), ``sink`` (the Rerun sink), ``barrier`` (agents and monitor: they get ready
#: and wait for the epoch), ``epoch`` (netem: started with the epoch once the barrier is
#: passed), ``together`` (no barrier: everyone started with a known epoch).
STAGES = ("router", "sink", "barrier", "epoch", "together")

#: The default stop escalation: SIGTERM, then SIGKILL, each with its deadline (wall s).
TERM_LADDER = (("TERM", 5.0), ("KILL", 2.0))


@dataclass(frozen=True)
class RestartPolicy:
    """How a process that exits is brought back (dora's ``restart_policy``, OTP's intensity).

    Attributes
    ----------
    mode : str
        One of :data:`RESTART_MODES`.
    limit : int
        Restarts (within ``window``) before the run gives up.
    backoff, backoff_max : float
        Wall seconds before the first restart; each next one waits twice as long,
        at most ``backoff_max``.
    window : float
        Wall seconds a restart counts towards ``limit`` (``inf``: for the whole run).
    """

    mode: str = "on-failure"
    limit: int = 5
    backoff: float = 0.5
    backoff_max: float = 8.0
    window: float = math.inf

    def __post_init__(self) -> None:
        if self.mode not in RESTART_MODES:
            raise ValueError(f"mode: expected one of {', '.join(RESTART_MODES)}, got {self.mode!r}")
        if self.limit < 0 or not self.backoff > 0 or self.backoff_max < self.backoff \
                or not self.window > 0:
            raise ValueError(f"invalid restart policy {self}")

    def restarts(self, code: int) -> bool:
        """Whether an exit with ``code`` (negative: the signal) is restarted."""
        return self.mode == "always" or (self.mode == "on-failure" and code != 0)

    def delay(self, n: int) -> float:
        """Wall seconds before restart ``n`` (1, 2, ...)."""
        return min(self.backoff * 2.0 ** (n - 1), self.backoff_max)


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the run.

    Attributes
    ----------
    role : str
        Its name in the run (``router``, ``viewer``, ``netem``, ``monitor``,
        ``agent<i>``); its log is ``logs/<role>.log``, its status
        ``status/<role>.json``.
    argv : tuple of str
        The command.  ``{epoch_ns}`` is replaced by the epoch when it starts.
    stage : str
        When it starts (:data:`STAGES`).
    ready : str or None
        The status phase that makes it ready at its start (``listening``,
        ``ready``, ``config``, ``running``); None: started is ready.
    ready_timeout : float
        Wall seconds it has to get ready at the run's start.
    restart : RestartPolicy
    hosts : tuple of str
        The roles the process carries (netem that is the run's router:
        ``("netem", "router")``); a kill or crash takes them all down.
    stop_group : int
        Stop order: lower groups stop first (agents, monitor, netem 0; the sink
        1, which finishes the recording; the router 2).
    stop_ladder : tuple of (str, float)
        Signals sent in turn to its process group, each with its deadline.
    watchdog : float
        Wall seconds without a heartbeat, once running, before it is declared
        hung and killed (0: not watched).
    startup_timeout : float
        Wall seconds a restarted process has to reach ``running`` (or its
        ``ready`` phase) before the watchdog treats it as hung.
    exit_ok : str
        When an exit with code 0 is the process's end rather than a failure:
        ``never``, ``end`` (in the run's last 2 s: an agent that reached its
        duration) or ``any`` (the monitor: its summary is written).
    depends_on : tuple of str
        Roles that must be ready before it starts (documentation of the order
        the stages give; checked when the plan is built).
    netns : str or None
        The network namespace it runs in (``ip netns exec``).
    serving : str
        The status phase in which it does its job: the watchdog watches it from
        then on, and a restarted process is back once it reaches it (``running``;
        a router: ``listening``; the sink: ``ready``).
    """

    role: str
    argv: tuple[str, ...]
    stage: str
    ready: str | None = None
    ready_timeout: float = 60.0
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    hosts: tuple[str, ...] = ()
    stop_group: int = 0
    stop_ladder: tuple[tuple[str, float], ...] = TERM_LADDER
    watchdog: float = 1.0
    startup_timeout: float = 120.0
    exit_ok: str = "never"
    depends_on: tuple[str, ...] = ()
    netns: str | None = None
    serving: str = "running"

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise ValueError(f"{self.role}: stage must be one of {STAGES}, got {self.stage!r}")
        if self.exit_ok not in ("never", "end", "any"):
            raise ValueError(f"{self.role}: exit_ok must be never, end or any")

    @property
    def carries(self) -> tuple[str, ...]:
        """The roles this process takes down when it dies."""
        return self.hosts or (self.role,)

    def command(self, epoch_ns: int | None) -> list[str]:
        """The argv to execute (in its namespace), the epoch filled in."""
        cmd = [a.replace("{epoch_ns}", str(epoch_ns)) if epoch_ns is not None else a
               for a in self.argv]
        if self.netns:
            cmd = ["ip", "netns", "exec", self.netns, *cmd]
        return cmd


@dataclass(frozen=True)
class ScheduledFault:
    """A process fault the supervisor executes: a scenario ``kill`` (SIGKILL at ``at``) or
    ``hang`` (SIGSTOP at ``at``, never continued: the watchdog kills it)."""

    index: int
    kind: str
    target: str
    at: float
    role: str


@dataclass(frozen=True)
class RunPlan:
    """Every process of one machine's share of a run, with the run's ports and paths."""

    run_id: str
    scenario: str
    run_dir: str
    time_scale: float
    duration: float
    processes: tuple[ProcessSpec, ...]
    faults: tuple[ScheduledFault, ...] = ()
    ports: dict = field(default_factory=dict)
    paths: dict = field(default_factory=dict)
    epoch: str = "barrier"

    def __post_init__(self) -> None:
        roles = [p.role for p in self.processes]
        if len(set(roles)) != len(roles):
            raise ValueError(f"a role twice in the plan: {roles}")
        order = {s: k for k, s in enumerate(STAGES)}
        by_role = {p.role: p for p in self.processes}
        for p in self.processes:
            for d in p.depends_on:
                q = by_role.get(d)
                if q is not None and order[q.stage] > order[p.stage]:
                    raise ValueError(f"{p.role} depends on {d}, which starts later ({q.stage})")

    def process(self, role: str) -> ProcessSpec:
        for p in self.processes:
            if p.role == role:
                return p
        raise KeyError(role)

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(p.role for p in self.processes)

    def to_dict(self) -> dict:
        d = asdict(self)
        for p in d["processes"]:
            p["stop_ladder"] = [list(x) for x in p["stop_ladder"]]
            if math.isinf(p["restart"]["window"]):
                p["restart"]["window"] = None
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)
