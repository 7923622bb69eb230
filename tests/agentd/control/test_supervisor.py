"""The supervisor as logic: a fake clock, a fake process spawner and fake status files.

Back-off, restart limits and windows, the kill schedule, give-up, unplanned crashes
and hangs in the faults record, returns, the watchdog and its start-up timeout, and
stop escalation, each in virtual time (the whole file runs in milliseconds).
"""

from __future__ import annotations

import math
import signal

import pytest

from agentd.control.plan import ProcessSpec, RestartPolicy, RunPlan, ScheduledFault
from agentd.control.supervisor import RunFailed, Supervisor, why

S = 1_000_000_000
T0 = 1_000 * S


class FakeClock:
    def __init__(self) -> None:
        self.now = T0

    def wall_ns(self) -> int:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(1, round(seconds * S))

    def advance(self, seconds: float) -> None:
        self.now += round(seconds * S)


class FakeProc:
    """A process: runs until told to exit, or until a signal it obeys."""

    def __init__(self, pid: int, clock: FakeClock, obeys=(signal.SIGTERM, signal.SIGINT),
                 exits_after: float = 0.0) -> None:
        self.pid = pid
        self.clock = clock
        self.code: int | None = None
        self.signals: list[tuple[int, int]] = []
        self.obeys = obeys
        self.exits_after = exits_after
        self._exit_at: tuple[int, int] | None = None

    def poll(self):
        if self.code is None and self._exit_at and self.clock.now >= self._exit_at[0]:
            self.code = self._exit_at[1]
        return self.code

    def signal(self, sig) -> None:
        self.signals.append((int(sig), self.clock.now))
        if self.code is not None:
            return
        if sig == signal.SIGKILL:
            self.code = -9
        elif sig in self.obeys:
            self._exit_at = (self.clock.now + round(self.exits_after * S), 0)

    def exit(self, code: int) -> None:
        self.code = code


class FakeSpawner:
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.pid = 100
        self.by_role: dict[str, list[FakeProc]] = {}
        self.obeys: dict[str, tuple] = {}

    def spawn(self, spec, argv, log):
        self.pid += 1
        p = FakeProc(self.pid, self.clock, obeys=self.obeys.get(spec.role,
                                                                 (signal.SIGTERM, signal.SIGINT)))
        self.by_role.setdefault(spec.role, []).append(p)
        return p

    def last(self, role) -> FakeProc:
        return self.by_role[role][-1]


class FakeStatus:
    def __init__(self) -> None:
        self.docs: dict[str, dict] = {}
        self.beats: dict[str, tuple[int, int, int]] = {}

    def status(self, role):
        return self.docs.get(role)

    def beat(self, role):
        return self.beats.get(role)

    def enter(self, role, pid, phase, wall_ns, **fields):
        d = self.docs.get(role)
        if d is None or d["pid"] != pid:
            d = {"pid": pid, "phases": {}}
        d = {**d, "phase": phase, "wall_ns": wall_ns, **fields}
        d["phases"] = {**d["phases"], phase: d["phases"].get(phase, wall_ns)}
        self.docs[role] = d
        self.beats[role] = (pid, self.beats.get(role, (0, 0, 0))[1] + 1, wall_ns)

    def tick(self, role, pid, wall_ns):
        b = self.beats.get(role, (pid, 0, 0))
        self.beats[role] = (pid, (b[1] if b[0] == pid else 0) + 1, wall_ns)


class Rig:
    """A supervisor over fakes, with its events, notes and faults records."""

    def __init__(self, *specs: ProcessSpec, accepts=None) -> None:
        self.clock = FakeClock()
        self.spawner = FakeSpawner(self.clock)
        self.status = FakeStatus()
        self.events: list[dict] = []
        self.notes: list[str] = []
        self.records: list[list] = []
        self.sup = Supervisor(specs, self.spawner, self.clock, self.status,
                              log_path=lambda r: "/dev/null", emit=self._emit,
                              note=self.notes.append, on_faults=self.records.append,
                              router_accepts=accepts)

    def _emit(self, event, role, t, wall_ns, **fields):
        self.events.append({"event": event, "role": role, "t": t, "wall_ns": wall_ns, **fields})

    def kinds(self, role=None) -> list[str]:
        return [e["event"] for e in self.events if role is None or e["role"] == role]

    def run_for(self, seconds: float, *, beat=(), step=0.05) -> None:
        """Step the supervisor for ``seconds`` of virtual time; ``beat`` roles keep beating."""
        end = self.clock.now + round(seconds * S)
        while self.clock.now < end:
            for r in beat:
                h = self.sup.handle(r)
                if h is not None and h.poll() is None:
                    self.status.tick(r, h.pid, self.clock.now)
            self.sup.step()
            self.clock.advance(step)

    def running(self, role, **fields) -> FakeProc:
        p = self.spawner.last(role)
        self.status.enter(role, p.pid, "running", self.clock.now, **fields)
        return p


def spec(role="agent1", **kw) -> ProcessSpec:
    kw.setdefault("restart", RestartPolicy("on-failure", limit=3, backoff=0.5, backoff_max=2.0))
    kw.setdefault("exit_ok", "end" if role.startswith("agent") else "never")
    return ProcessSpec(role, ("true",), "together", **kw)


def started(*specs, epoch_s=0.0, scale=1.0, duration=400.0) -> Rig:
    rig = Rig(*specs)
    rig.sup.set_epoch(T0 + round(epoch_s * S), scale, duration)
    for s in specs:
        rig.sup.start(s.role)
    return rig


# ---------------------------------------------------------------------------- restarts


def test_backoff_doubles_and_is_capped():
    rig = started(spec(restart=RestartPolicy("on-failure", limit=5, backoff=0.5,
                                             backoff_max=1.5)))
    delays = []
    for _ in range(4):
        rig.spawner.last("agent1").exit(1)
        t_exit = rig.clock.now
        n = len(rig.spawner.by_role["agent1"])
        rig.sup.step()
        sched = [e for e in rig.events if e["event"] == "restart-scheduled"][-1]
        delays.append(sched["in_ms"])
        # nothing is started before the back-off has elapsed ...
        rig.clock.advance(sched["in_ms"] / 1000 - 0.01)
        rig.sup.step()
        assert len(rig.spawner.by_role["agent1"]) == n
        # ... and it is once it has
        rig.clock.advance(0.02)
        rig.sup.step()
        assert len(rig.spawner.by_role["agent1"]) == n + 1
        assert rig.clock.now - t_exit >= sched["in_ms"] * 1_000_000
    assert delays == [500, 1000, 1500, 1500]
    assert rig.kinds("agent1")[:5] == ["start", "exit", "fault", "restart-scheduled", "restart"]
    ex = [e for e in rig.events if e["event"] == "exit"][0]
    assert ex["how"] == "code 1" and ex["rc"] == 1


def test_limit_gives_up_and_says_why():
    rig = started(spec(restart=RestartPolicy("always", limit=2, backoff=0.1, backoff_max=0.1)))
    for _ in range(2):
        rig.spawner.last("agent1").exit(1)
        rig.run_for(0.2)
    rig.spawner.last("agent1").signal(signal.SIGKILL)
    with pytest.raises(RunFailed, match=r"agent1 exited with signal KILL and its restart policy "
                                        r"\(always\) gave up after 2 restarts"):
        rig.sup.step()
    assert rig.kinds()[-1] == "give-up"


def test_window_forgets_old_restarts():
    pol = RestartPolicy("on-failure", limit=1, backoff=0.1, backoff_max=0.1, window=10.0)
    rig = started(spec(restart=pol))
    rig.spawner.last("agent1").exit(2)
    rig.run_for(0.5)
    rig.run_for(11.0)                      # the first restart leaves the window
    rig.spawner.last("agent1").exit(2)
    rig.run_for(0.5)                       # a second restart is allowed
    assert len(rig.spawner.by_role["agent1"]) == 3
    rig.spawner.last("agent1").exit(2)     # but not a third within 10 s
    with pytest.raises(RunFailed, match="gave up after 1 restarts within 10 s"):
        rig.sup.step()


@pytest.mark.parametrize("mode, code, restarted", [
    ("never", 1, False), ("never", -9, False), ("on-failure", 0, False),
    ("on-failure", 3, True), ("always", 0, True)])
def test_policies(mode, code, restarted):
    rig = started(spec("netem", restart=RestartPolicy(mode, limit=3)))
    rig.clock.advance(5)
    rig.spawner.last("netem").exit(code)
    if restarted:
        rig.run_for(1.0)
        assert len(rig.spawner.by_role["netem"]) == 2
    else:
        with pytest.raises(RunFailed, match=rf"netem \(pid \d+\) exited with {why(code)} "
                                            rf"\(restart policy {mode}\)"):
            rig.sup.step()


def test_a_clean_end_is_not_a_failure():
    rig = started(spec("monitor", exit_ok="any", restart=RestartPolicy("never")),
                  spec("agent1"), duration=100.0)
    rig.clock.advance(50)
    rig.spawner.last("monitor").exit(0)
    rig.sup.step()
    assert "monitor" in rig.sup.finished
    # an agent that ends early with code 0 is a failure of the run's plan: restarted as on-failure
    # says (not at all), i.e. the run stops ...
    rig.spawner.last("agent1").exit(0)
    with pytest.raises(RunFailed, match="agent1"):
        rig.sup.step()
    # ... but at its duration, the end of the run, it is done
    rig2 = started(spec("agent1"), duration=100.0)
    rig2.clock.advance(99.5)
    rig2.spawner.last("agent1").exit(0)
    rig2.sup.step()
    assert rig2.sup.finished == {"agent1"}


def test_no_restart_in_the_last_second():
    rig = started(spec("agent1"), duration=100.0)
    rig.clock.advance(99.5)
    rig.spawner.last("agent1").exit(1)
    with pytest.raises(RunFailed):
        rig.sup.step()


# ---------------------------------------------------------------------------- faults


def test_scheduled_kill_on_time_and_its_return():
    rig = started(spec("agent2"), scale=10.0)
    rig.sup.schedule([ScheduledFault(0, "kill", "agent2", 100.0, "agent2")])
    first = rig.spawner.last("agent2")
    rig.run_for(9.9)
    assert first.code is None                  # t = 99: not yet
    rig.run_for(0.15)
    assert first.signals and first.signals[0][0] == signal.SIGKILL
    kill_at = (first.signals[0][1] - T0) / S * 10
    assert 100.0 <= kill_at < 100.6
    rig.run_for(0.6)                           # restarted after the 0.5 s back-off
    assert len(rig.spawner.by_role["agent2"]) == 2
    assert rig.records[-1] == [{"index": 0, "kind": "kill", "target": "agent2",
                                "at": pytest.approx(kill_at, abs=1e-3), "back": None}]
    rig.running("agent2", back=108.25, restored=99.0)
    rig.sup.step()
    assert rig.records[-1][0]["back"] == 108.25
    assert rig.records[-1][0]["restored"] == 99.0      # the checkpoint it really restored
    back = [e for e in rig.events if e["event"] == "back"]
    assert back and back[0]["index"] == 0 and back[0]["back"] == 108.25


def test_kill_of_netem_that_is_the_router_records_both_returns():
    rig = started(spec("netem", hosts=("netem", "router")), scale=20.0)
    rig.sup.schedule([ScheduledFault(3, "kill", "router", 40.0, "netem")])
    rig.run_for(2.1)
    rig.run_for(0.6)
    p = rig.spawner.last("netem")
    rig.status.enter("netem", p.pid, "listening", rig.clock.now)
    t_listen = rig.sup.t(rig.clock.now)
    rig.run_for(0.3)
    rig.status.enter("netem", p.pid, "running", rig.clock.now, back=rig.sup.t(rig.clock.now))
    rig.sup.step()
    rec = rig.records[-1][0]
    assert rec["index"] == 3 and rec["target"] == "router" and rec["hosts"] == ["netem", "router"]
    assert rec["at"] < rec["router_back"] == t_listen < rec["back"]


def test_unplanned_crash_is_recorded_for_the_prediction():
    rig = started(spec("agent3"), scale=20.0)
    rig.clock.advance(6.5)                     # t = 130
    rig.status.tick("agent3", rig.spawner.last("agent3").pid, rig.clock.now)  # its last beat
    rig.spawner.last("agent3").signal(signal.SIGKILL)   # kill -9 by someone else
    rig.clock.advance(0.1)                     # seen one pass later: at is its last beat
    rig.sup.step()
    rec = rig.records[-1]
    assert rec == [{"index": None, "kind": "kill", "cause": "crash", "target": "agent3",
                    "at": 130.0, "back": None}]
    rig.run_for(0.6)
    rig.running("agent3", back=141.0)
    rig.sup.step()
    assert rig.records[-1][0]["back"] == 141.0
    assert [e["event"] for e in rig.events if e["role"] == "agent3"].count("fault") == 1


def test_an_exit_before_the_epoch_is_not_a_fault():
    rig = started(spec("agent1"), epoch_s=30.0)
    rig.spawner.last("agent1").exit(1)
    rig.sup.step()
    assert rig.sup.faults_record() == []


# ---------------------------------------------------------------------------- watchdog


def test_watchdog_kills_a_hung_process_and_records_the_hang():
    rig = started(spec("agent2", watchdog=1.0), scale=4.0)
    rig.running("agent2")
    rig.run_for(3.0, beat=["agent2"])
    assert rig.kinds("agent2") == ["start"]          # beating: left alone
    first = rig.spawner.last("agent2")
    last_beat = rig.clock.now
    rig.run_for(1.5)                                  # SIGSTOP: no more beats
    hung = [e for e in rig.events if e["event"] == "hung"]
    assert len(hung) == 1
    assert 1.0 <= (hung[0]["wall_ns"] - last_beat) / S <= 1.1   # within watchdog + one pass
    assert first.signals[0][0] == signal.SIGKILL
    assert rig.kinds("agent2")[:5] == ["start", "hung", "kill", "exit", "restart-scheduled"]
    rec = rig.records[-1][0]
    assert rec["cause"] == "hang" and rec["index"] is None
    assert rec["at"] == pytest.approx(rig.sup.t(last_beat), abs=0.25)
    rig.run_for(0.6)
    rig.running("agent2", back=20.0)
    rig.sup.step()
    assert rig.records[-1][0]["back"] == 20.0


def test_watchdog_spares_a_slow_start_until_its_startup_timeout():
    rig = started(spec("agent1", watchdog=1.0, startup_timeout=30.0))
    rig.run_for(5.0)                         # first start, not running yet: the launcher waits
    assert "hung" not in rig.kinds()
    rig.spawner.last("agent1").exit(1)
    rig.run_for(25.0)                        # restarted, importing for 25 s: not a hang
    assert "hung" not in rig.kinds()
    rig.run_for(6.0)                         # beyond the start-up timeout
    assert rig.kinds().count("hung") == 1
    assert "not running 30 s after its start" in rig.events[rig.kinds().index("hung")]["how"]


def test_watchdog_waits_for_the_epoch():
    rig = started(spec("agent1", watchdog=1.0), epoch_s=3.0)
    rig.running("agent1")                 # running, sleeping until its first tick at the epoch
    rig.run_for(3.5)
    assert "hung" not in rig.kinds()
    rig.run_for(1.0)
    assert rig.kinds().count("hung") == 1


def test_watchdog_off():
    rig = started(spec("agent1", watchdog=0.0))
    rig.running("agent1")
    rig.run_for(10.0)
    assert "hung" not in rig.kinds()


# ---------------------------------------------------------------------------- stopping


def test_stop_order_and_escalation():
    rig = started(spec("agent1"), spec("viewer", stop_group=1,
                                       stop_ladder=(("TERM", 10.0), ("KILL", 2.0))),
                  spec("router", stop_group=2))
    rig.spawner.by_role["agent1"][0].obeys = ()          # ignores SIGTERM
    rig.spawner.by_role["viewer"][0].exits_after = 3.0   # finishes its recording first
    t0 = rig.clock.now
    rig.sup.stop()
    a, v, r = (rig.spawner.last(x) for x in ("agent1", "viewer", "router"))
    assert [s for s, _ in a.signals][:2] == [signal.SIGTERM, signal.SIGKILL]
    assert (a.signals[1][1] - t0) / S == pytest.approx(5.0, abs=0.1)   # TERM's deadline
    # the viewer only after the agents are gone, and given its time; the router last
    assert v.signals[0][1] >= a.signals[1][1]
    assert v.code == 0 and r.code == 0
    assert r.signals[0][1] >= v.signals[0][1] + 3 * S
    assert all(p.code is not None for p in (a, v, r))


def test_stop_cancels_pending_restarts():
    rig = started(spec("agent1"))
    rig.spawner.last("agent1").exit(1)
    rig.sup.step()
    rig.sup.stop()
    rig.run_for(5.0)
    assert len(rig.spawner.by_role["agent1"]) == 1


def test_nap_shortens_before_a_kill():
    rig = started(spec("agent1", watchdog=0.0))
    rig.sup.schedule([ScheduledFault(0, "kill", "agent1", 0.05, "agent1")])
    assert rig.sup.nap() == pytest.approx(0.05, abs=1e-3)


def test_plan_checks_its_order_and_roles():
    a = ProcessSpec("agent1", ("agentd",), "barrier", depends_on=("netem",))
    n = ProcessSpec("netem", ("netem",), "epoch")
    with pytest.raises(ValueError, match="depends on netem, which starts later"):
        RunPlan("r", "s", "/tmp", 1.0, 10.0, (a, n))
    with pytest.raises(ValueError, match="a role twice"):
        RunPlan("r", "s", "/tmp", 1.0, 10.0, (spec("x"), spec("x")))
    d = RunPlan("r", "s", "/tmp", 1.0, 10.0, (spec("agent1"),)).to_dict()
    assert d["processes"][0]["restart"]["window"] is None
    assert RestartPolicy("always", backoff=1, backoff_max=3).delay(5) == 3
    assert not math.isfinite(RestartPolicy().window)


def test_a_router_is_back_when_it_listens_and_is_watched_from_then():
    rig = started(spec("router", serving="listening", watchdog=1.0), scale=20.0)
    p = rig.spawner.last("router")
    rig.status.enter("router", p.pid, "listening", rig.clock.now)
    rig.run_for(2.0, beat=["router"])
    p.signal(signal.SIGKILL)
    rig.run_for(0.6)
    q = rig.spawner.last("router")
    assert q is not p
    rig.status.enter("router", q.pid, "listening", rig.clock.now)
    t_back = rig.sup.t(rig.clock.now)
    rig.sup.step()
    assert rig.records[-1][0]["back"] == t_back
    rig.run_for(1.5)                          # listening, but no more beats: hung
    assert rig.kinds("router").count("hung") == 1


def test_a_scheduled_hang_is_stopped_then_killed_by_the_watchdog():
    rig = started(spec("agent1", watchdog=1.0), scale=20.0)
    rig.running("agent1")
    rig.sup.schedule([ScheduledFault(2, "hang", "agent1", 40.0, "agent1")])
    p = rig.spawner.last("agent1")
    rig.run_for(2.0, beat=["agent1"])
    rig.sup.step()                             # t = 40: SIGSTOP (and no more beats)
    assert p.signals and p.signals[0][0] == signal.SIGSTOP and p.code is None
    t_stop = p.signals[0][1]
    rig.run_for(1.3)
    assert [s for s, _ in p.signals] == [signal.SIGSTOP, signal.SIGKILL]
    assert 1.0 <= (p.signals[1][1] - t_stop) / S <= 1.2
    rec = rig.records[-1]
    assert len(rec) == 1 and rec[0]["index"] == 2 and "cause" not in rec[0]


def test_a_router_is_back_when_its_port_accepts():
    """Before its Zenoh session is open and its status says listening: the clients reconnect
    as soon as the port accepts."""
    port_open = []
    rig = Rig(spec("router", serving="listening"), accepts=lambda: bool(port_open))
    rig.sup.set_epoch(T0, 20.0, 400.0)
    rig.sup.start("router")
    rig.clock.advance(3.0)
    rig.spawner.last("router").signal(signal.SIGKILL)
    rig.run_for(0.7)                           # restarted, its port not yet bound
    port_open.append(1)
    t_accept = rig.sup.t(rig.clock.now)
    rig.sup.step()
    rig.clock.advance(0.45)                    # its session opens later
    q = rig.spawner.last("router")
    rig.status.enter("router", q.pid, "listening", rig.clock.now)
    rig.sup.step()
    rec = rig.records[-1][0]
    assert rec["router_back"] == t_accept and rec["back"] == t_accept
