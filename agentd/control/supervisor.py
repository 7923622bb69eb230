"""The supervisor: starts the plan's processes, restarts them per policy, executes the
scheduled kills, kills what hangs, and records every fault for the prediction.

It is logic with two seams, so that it is tested in milliseconds (tests/agentd/control):

- a :class:`Spawner` starts a process and returns a :class:`Handle` (poll,
  signal its group); :class:`PosixSpawner` is the real one, a fake one scripts
  exits and hangs;
- a :class:`Clock` (wall ns, sleep); :class:`SystemClock` is the real one.

Readiness, returns and heartbeats come from each node's status file
(:mod:`mascore.status`), read through a :class:`StatusReader`; never from log text.

The executed-faults record (``faults.json``, :meth:`Supervisor.faults_record`)
holds one record per outage of a process: the scenario's kills
(``{"index", "kind": "kill", "target", "at", "back"}``) and the outages nobody
planned, a crash or a hang (``"index": null, "cause": "crash" | "hang"``).
:func:`scenario.faults.with_executed` turns them into the faults the offline
prediction replays (docs/faults.md).
"""

from __future__ import annotations

import functools
import math
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from agentd.control.plan import ProcessSpec, ScheduledFault
from mascore.status import read_beat, read_status
from scenario.faults import KINDS

__all__ = ["Clock", "SystemClock", "Handle", "Spawner", "PosixSpawner", "StatusReader",
           "FileStatus", "Supervisor", "RunFailed", "why"]

#: Roles whose return is their Zenoh router accepting sessions again.
ROUTER = "router"


class RunFailed(RuntimeError):
    """The run cannot go on: a process exited that its policy does not bring back.

    ``exited``: the role of that process (None: another reason)."""

    def __init__(self, message: str, exited: str | None = None) -> None:
        super().__init__(message)
        self.exited = exited


class Clock(Protocol):
    def wall_ns(self) -> int: ...

    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    """The wall clock (``time.time_ns``) and ``time.sleep``."""

    def wall_ns(self) -> int:
        return time.time_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class Handle(Protocol):
    pid: int

    def poll(self) -> int | None:
        """None while it runs, else its return code (negative: killed by that signal)."""

    def signal(self, sig: int) -> None:
        """Send ``sig`` to its process group."""


class Spawner(Protocol):
    def spawn(self, spec: ProcessSpec, argv: list[str], log: str) -> Handle: ...


class StatusReader(Protocol):
    def status(self, role: str) -> dict | None: ...

    def beat(self, role: str) -> tuple[int, int, int] | None: ...


class FileStatus:
    """Status files ``DIR/<role>.json`` and heartbeats ``DIR/<role>.json.beat``."""

    def __init__(self, directory: str) -> None:
        self.dir = directory

    def path(self, role: str) -> str:
        return os.path.join(self.dir, f"{role}.json")

    def status(self, role: str) -> dict | None:
        return read_status(self.path(role))

    def beat(self, role: str) -> tuple[int, int, int] | None:
        return read_beat(self.path(role))


def _child_setup(parent: int) -> None:  # pragma: no cover - runs in the child
    # SIGTERM when the launcher dies without stopping its children (PR_SET_PDEATHSIG);
    # a launcher that died between the fork and the prctl sent none: do not start then
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:
        os._exit(1)


class _Popen:
    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.pid = proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            pass
        except PermissionError:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass


class PosixSpawner:
    """Each process in its own session and process group, output appended to its log."""

    def spawn(self, spec: ProcessSpec, argv: list[str], log: str) -> Handle:
        with open(log, "ab") as f:
            proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True,
                                    preexec_fn=functools.partial(_child_setup, os.getpid()))
        return _Popen(proc)


def why(code: int) -> str:
    """``code N`` or ``signal NAME`` of a return code (negative: a signal)."""
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name.removeprefix('SIG')}"
        except ValueError:
            return f"signal {-code}"
    return f"code {code}"


@dataclass
class _Outage:
    """A process down (killed, crashed or hung), until it is back."""

    role: str
    at: float | None            # scenario s when it went down
    cause: str                  # kill | crash | hang
    carries: tuple[str, ...]
    index: int | None = None    # the scenario fault's index (planned kills)
    target: str = ""
    back: float | None = None
    router_back: float | None = None
    restored: float | None = None    # an agent: the checkpoint it restored

    def record(self) -> dict:
        rec = {"index": self.index, "kind": "kill", "target": self.target or self.role,
               "at": self.at, "back": self.back}
        if self.index is None:
            rec["cause"] = self.cause
        if len(self.carries) > 1 or self.carries != (rec["target"],):
            rec["hosts"] = list(self.carries)
        if self.router_back is not None and self.back is not None:
            rec["router_back"] = self.router_back
        if self.restored is not None and self.back is not None:
            rec["restored"] = self.restored
        return rec


@dataclass
class _Proc:
    spec: ProcessSpec
    handle: Handle | None = None
    restarts: int = 0
    restart_times: list = field(default_factory=list)
    next_ns: int | None = None       # a restart is due then
    done: int | None = None          # its final return code
    spawned_ns: int = 0
    beat: tuple[int, int] = (0, 0)   # (count, wall ns seen) of the current pid
    outage: _Outage | None = None
    hung_reported: bool = False


class Supervisor:
    """Executes a plan's processes (see the module docstring).

    Parameters
    ----------
    specs : iterable of ProcessSpec
    spawner : Spawner
    clock : Clock
    status : StatusReader
    log_path : callable
        ``role -> path`` of its log.
    emit : callable
        ``emit(event, role, t, wall_ns, **fields)``: one event (``start``,
        ``exit``, ``restart-scheduled``, ``restart``, ``give-up``, ``fault``,
        ``hung``, ``kill``, ``back``).
    note : callable
        One line for the user (stderr).
    on_faults : callable
        Called with :meth:`faults_record` whenever it changes.
    """

    def __init__(self, specs, spawner: Spawner, clock: Clock, status: StatusReader, *,
                 log_path: Callable[[str], str], emit: Callable[..., None],
                 note: Callable[[str], None] = lambda s: None,
                 on_faults: Callable[[list], None] = lambda r: None,
                 on_spawn: Callable[[str, int, list], None] = lambda r, p, a: None,
                 router_accepts: Callable[[], bool] | None = None) -> None:
        self.procs: dict[str, _Proc] = {s.role: _Proc(s) for s in specs}
        self.spawner = spawner
        self.clock = clock
        self.status = status
        self.log_path = log_path
        self._emit = emit
        self.note = note
        self.on_faults = on_faults
        self.on_spawn = on_spawn
        # does the run's router accept connections (a TCP connect to its port)?  A restarted
        # router binds its port before its Zenoh session is open and its status says
        # listening; the clients reconnect as soon as the port accepts (0.45 s earlier on a
        # loaded host: 9 s of scenario at time scale 20)
        self.router_accepts = router_accepts
        self.epoch_ns: int | None = None
        self.end_ns: int | None = None
        self.time_scale = 1.0
        self.kills: list[tuple[int, ScheduledFault]] = []   # (wall ns due, fault)
        self.outages: list[_Outage] = []
        self.finished: set[str] = set()
        self.stopping = False

    # -- time ---------------------------------------------------------------

    def set_epoch(self, epoch_ns: int, time_scale: float, duration: float) -> None:
        self.epoch_ns = int(epoch_ns)
        self.time_scale = float(time_scale)
        self.end_ns = self.epoch_ns + round(duration / self.time_scale * 1e9)

    def t(self, wall_ns: int) -> float | None:
        """Scenario seconds at ``wall_ns`` (3 decimals); None before the epoch is fixed."""
        if self.epoch_ns is None:
            return None
        return round((wall_ns - self.epoch_ns) * 1e-9 * self.time_scale, 3)

    def emit(self, event: str, role: str, wall_ns: int | None = None, **fields) -> None:
        now = self.clock.wall_ns() if wall_ns is None else wall_ns
        self._emit(event, role, self.t(now), now, **fields)

    # -- starting -----------------------------------------------------------

    def start(self, role: str) -> Handle:
        """Start ``role`` for the first time (its log truncated)."""
        p = self.procs[role]
        open(self.log_path(role), "w").close()
        return self._launch(p)

    def _launch(self, p: _Proc) -> Handle:
        argv = p.spec.command(self.epoch_ns)
        p.handle = self.spawner.spawn(p.spec, argv, self.log_path(p.spec.role))
        p.spawned_ns = self.clock.wall_ns()
        p.beat = (0, p.spawned_ns)
        p.hung_reported = False
        self.on_spawn(p.spec.role, p.handle.pid, argv)
        self.emit("start", p.spec.role, pid=p.handle.pid, restarts=p.restarts)
        return p.handle

    def handle(self, role: str) -> Handle | None:
        return self.procs[role].handle

    def phase(self, role: str) -> dict | None:
        """The status of ``role``'s current process (None: none yet, or of an older pid)."""
        p = self.procs[role]
        st = self.status.status(role)
        if st is None or p.handle is None or st.get("pid") != p.handle.pid:
            return None
        return st

    def wait_ready(self, role: str, phase: str, timeout: float) -> dict:
        """Block until ``role`` reached ``phase`` (or a later one); RunFailed if it exits first
        or after ``timeout`` wall seconds."""
        p = self.procs[role]
        end = self.clock.wall_ns() + timeout * 1e9
        while True:
            st = self.phase(role)
            if st is not None and phase in st.get("phases", {}):
                return st
            code = p.handle.poll()
            if code is not None:
                raise RunFailed(f"{role} exited with {why(code)} before it was ready")
            if self.clock.wall_ns() >= end:
                raise RunFailed(f"{role} not ready after {timeout:g} s")
            self.clock.sleep(0.02)

    # -- the scheduled faults -----------------------------------------------

    def schedule(self, faults) -> None:
        """The scenario's kills, due at ``epoch + at / time_scale`` (needs the epoch)."""
        assert self.epoch_ns is not None
        for f in faults:
            if f.role not in self.procs:
                self.note(f"fault {f.index} ({f.kind} {f.target} at t={f.at:g}): {f.role} is "
                          "not started here; skipped")
                continue
            due = self.epoch_ns + round(f.at / self.time_scale * 1e9)
            self.kills.append((due, f))
        self.kills.sort(key=lambda x: x[0])
        self.on_faults(self.faults_record())

    def _do_kills(self, now: int) -> None:
        while self.kills and self.kills[0][0] <= now:
            _, f = self.kills.pop(0)
            p = self.procs[f.role]
            if p.handle is None or p.done is not None or p.outage is not None:
                self.note(f"fault {f.index}: {f.role} is not running at t={self.t(now)}; skipped")
                continue
            # the kind's signal: a kill SIGKILL; a hang SIGSTOP, never continued (the
            # watchdog resolves it)
            p.handle.signal(getattr(signal, f"SIG{KINDS[f.kind].signal}"))
            o = _Outage(f.role, self.t(now), f.kind, p.spec.carries, index=f.index,
                        target=f.target)
            p.outage = o
            self.outages.append(o)
            self.emit("fault", f.role, now, kind=f.kind, index=f.index, target=f.target,
                      pid=p.handle.pid)
            what = "kill -STOP" if f.kind == "hang" else "kill -9"
            self.note(f"fault {f.index}: {what} {f.target} (pid {p.handle.pid}) at t={o.at}")
            self.on_faults(self.faults_record())

    # -- one pass -----------------------------------------------------------

    def step(self) -> None:
        """Kills due, restarts due, exits, hangs and returns; RunFailed when the run must stop."""
        now = self.clock.wall_ns()
        self._do_kills(now)
        for p in self.procs.values():
            if p.next_ns is not None and now >= p.next_ns:
                p.next_ns = None
                self.emit("restart", p.spec.role, restart=p.restarts)
                self._launch(p)
        for p in self.procs.values():
            if p.handle is None or p.done is not None or p.next_ns is not None:
                continue
            code = p.handle.poll()
            if code is not None:
                self._exited(p, code)
            else:
                self._watch(p)
        self._check_back()

    def _exited(self, p: _Proc, code: int) -> None:
        role, now = p.spec.role, self.clock.wall_ns()
        near_end = self.end_ns is not None and now >= self.end_ns - 2_000_000_000
        if code == 0 and (p.spec.exit_ok == "any" or (p.spec.exit_ok == "end" and near_end)):
            p.done = 0
            self.finished.add(role)
            self.emit("exit", role, pid=p.handle.pid, how="code 0")
            return
        self.emit("exit", role, pid=p.handle.pid, how=why(code), rc=code if code >= 0
                  else 128 - code)
        pol = p.spec.restart
        again = pol.restarts(code)
        if self.end_ns is not None and now >= self.end_ns - 1_000_000_000:
            again = False     # a process that dies in the run's last second is not brought back
        if not again:
            p.done = code
            raise RunFailed(f"{role} (pid {p.handle.pid}) exited with {why(code)} (restart "
                            f"policy {pol.mode})", exited=role)
        p.restart_times = [x for x in p.restart_times if now - x < pol.window * 1e9]
        n = len(p.restart_times) + 1
        if n > pol.limit:
            p.done = code
            self.emit("give-up", role, restarts=n - 1, how=why(code))
            within = "" if math.isinf(pol.window) else f" within {pol.window:g} s"
            raise RunFailed(f"{role} exited with {why(code)} and its restart policy "
                            f"({pol.mode}) gave up after {n - 1} restarts{within}", exited=role)
        if p.outage is None and self.epoch_ns is not None and now >= self.epoch_ns:
            # nobody planned this one: it goes into the record as a crash, at its last
            # heartbeat (it made progress until then; the poll that saw it is later)
            b = self.status.beat(role)
            at_ns = now if b is None or b[0] != p.handle.pid else min(now, max(b[2],
                                                                               self.epoch_ns))
            o = _Outage(role, self.t(at_ns), "crash", p.spec.carries)
            p.outage = o
            self.outages.append(o)
            self.emit("fault", role, now, kind="crash", how=why(code), pid=p.handle.pid)
            self.on_faults(self.faults_record())
        delay = pol.delay(n)
        p.restarts += 1
        p.restart_times.append(now)
        p.next_ns = now + round(delay * 1e9)
        self.emit("restart-scheduled", role, in_ms=round(delay * 1000), restart=n,
                  limit=pol.limit)
        self.note(f"{role} exited with {why(code)}; restart {n} of {pol.limit} in "
                  f"{delay:.1f} s (policy {pol.mode})")

    def _watch(self, p: _Proc) -> None:
        """The watchdog: a running process whose heartbeat stopped is hung."""
        spec = p.spec
        if not spec.watchdog or self.stopping or p.hung_reported:
            return
        now = self.clock.wall_ns()
        b = self.status.beat(spec.role)
        st = self.phase(spec.role)
        running = st is not None and spec.serving in st.get("phases", {})
        if b is not None and b[0] == p.handle.pid and b[1] != p.beat[0]:
            p.beat = (b[1], now)
            return
        if not running:
            # not yet running: a restarted process gets its start-up timeout (a slow cold
            # start is not a hang); the run's first start is waited for by the launcher
            if p.restarts and now - p.spawned_ns > spec.startup_timeout * 1e9:
                self._hung(p, now, p.spawned_ns, f"not running {spec.startup_timeout:g} s "
                                                 "after its start")
            return
        # the time before the epoch does not count: a node that is running waits for it
        last = max(p.beat[1], b[2] if b is not None and b[0] == p.handle.pid else 0,
                   self.epoch_ns or 0)
        if now - last > spec.watchdog * 1e9:
            self._hung(p, now, last, f"no heartbeat for {(now - last) * 1e-9:.2f} s")

    def _hung(self, p: _Proc, now: int, since_ns: int, how: str) -> None:
        role = p.spec.role
        p.hung_reported = True
        self.emit("hung", role, now, pid=p.handle.pid, how=how, since=self.t(since_ns))
        self.note(f"{role} (pid {p.handle.pid}) is hung ({how}): kill -9")
        p.handle.signal(signal.SIGKILL)
        self.emit("kill", role, now, pid=p.handle.pid, signal="KILL")
        if p.outage is None and self.epoch_ns is not None:
            o = _Outage(role, self.t(max(since_ns, self.epoch_ns)), "hang", p.spec.carries)
            p.outage = o
            self.outages.append(o)
            self.on_faults(self.faults_record())

    def _check_back(self) -> None:
        changed = False
        for p in self.procs.values():
            o = p.outage
            if o is None or p.next_ns is not None or p.restarts == 0 or p.done is not None:
                continue
            if ROUTER in o.carries and o.router_back is None and self.router_accepts is not None \
                    and p.handle.poll() is None and self.router_accepts():
                o.router_back = self.t(self.clock.wall_ns())
            st = self.phase(p.spec.role)
            if st is None:
                continue
            phases = st.get("phases", {})
            if ROUTER in o.carries and o.router_back is None and "listening" in phases:
                o.router_back = self.t(phases["listening"])
            serving = p.spec.serving
            if serving not in phases:
                continue
            back = st.get("back")
            o.back = float(back) if isinstance(back, (int, float)) else self.t(phases[serving])
            if p.spec.role == ROUTER and o.router_back is not None:
                o.back = min(o.back, o.router_back)     # a router is back when it accepts
            restored = st.get("restored")
            if isinstance(restored, (int, float)) and o.at is not None:
                o.restored = min(float(restored), o.at)
            if o.router_back is None and ROUTER in o.carries:
                o.router_back = o.back
            if o.at is not None and o.back <= o.at:
                o.back = o.at + 0.001
            if o.router_back is not None:
                o.router_back = min(max(o.router_back, o.at + 0.001), o.back)
            p.outage = None
            fields = {"back": o.back}
            if o.index is not None:
                fields["index"] = o.index
            else:
                fields["cause"] = o.cause
            self.emit("back", p.spec.role, **fields)
            changed = True
        if changed:
            self.on_faults(self.faults_record())

    def faults_record(self) -> list[dict]:
        """The outages so far, in the order they began (``faults.json``)."""
        return [o.record() for o in self.outages if o.at is not None]

    def nap(self) -> float:
        """Seconds the loop may sleep: 0.25, less before a kill or restart, 0.02 while a
        process is awaited back, 0.1 while a watchdog runs."""
        now = self.clock.wall_ns()
        nap = 0.25
        if any(p.spec.watchdog and p.handle is not None and p.done is None
               for p in self.procs.values()):
            nap = 0.1
        if any(p.outage is not None for p in self.procs.values()):
            nap = 0.02
        for due, _ in self.kills[:1]:
            nap = min(nap, (due - now) * 1e-9)
        for p in self.procs.values():
            if p.next_ns is not None:
                nap = min(nap, (p.next_ns - now) * 1e-9)
        return max(nap, 0.001)

    # -- stopping -----------------------------------------------------------

    def alive(self, role: str) -> bool:
        p = self.procs[role]
        return p.handle is not None and p.done is None and p.handle.poll() is None

    def stop(self, roles=None) -> None:
        """Stop ``roles`` (default all), group by group in stop order, each process through
        its ladder of signals and deadlines (SIGTERM, then SIGKILL)."""
        self.stopping = True
        roles = list(self.procs) if roles is None else list(roles)
        for p in self.procs.values():
            if p.spec.role in roles:
                p.next_ns = None
        groups = sorted({self.procs[r].spec.stop_group for r in roles})
        for g in groups:
            members = [self.procs[r] for r in roles if self.procs[r].spec.stop_group == g]
            self._escalate(members)

    def _escalate(self, members) -> None:
        ladder_len = max(len(p.spec.stop_ladder) for p in members)
        for k in range(ladder_len):
            live = [p for p in members if p.handle is not None and p.handle.poll() is None]
            if not live:
                break
            end = 0
            now = self.clock.wall_ns()
            for p in live:
                if k < len(p.spec.stop_ladder):
                    sig, deadline = p.spec.stop_ladder[k]
                    p.handle.signal(getattr(signal, f"SIG{sig}"))
                    end = max(end, now + round(deadline * 1e9))
            while self.clock.wall_ns() < end and any(p.handle.poll() is None for p in live):
                self.clock.sleep(0.05)
        for p in members:
            if p.handle is not None:
                p.handle.signal(signal.SIGKILL)    # stragglers left in the group
                code = p.handle.poll()
                if p.done is None and code is not None:
                    p.done = code
