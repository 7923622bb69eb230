"""``agentd run``: one agent as an OS process, on the wall clock, over Zenoh.

``agentd run SCENARIO --agent I --gains FILE --run-id ID --epoch-ns NS
--time-scale S --connect EP`` runs agent ``I`` (0 = the leader) of the
scenario.  This module is the process around the loop: the configuration
(:class:`RunConfig`), loading the scenario, the gains and the model
(:func:`load_agent`, which takes the tick grid and the keys from
:func:`netem.wiring.build_wiring`, as every driver does), the Zenoh session,
the liveliness token, signals, Rerun and the exit summary (:func:`main`).
The loop itself, written against :class:`mascore.bus.Bus`, is
:class:`agentd.runtime.AgentRuntime` (re-exported here).

With ``--checkpoint-dir DIR`` the agent writes ``DIR/agent<i>.ckpt`` every
``runtime.checkpoint_period`` scenario seconds (:mod:`agentd.checkpoint`), and
a restarted agent of the same run and epoch restores the newest usable one,
catches up and prints one line ``agent <i>: restored checkpoint t=<t>
(scenario s), rejoined at t=<t>`` (``docs/faults-checkpoint.md``).
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from agentd import rrlog
from agentd.checkpoint import CheckpointWriter, Identity, load_checkpoint
from agentd.model import build_agent
from agentd.recovery import checkpoint_every
from agentd.runtime import COUNTER_EVERY, AgentRuntime, percentiles_ms
from mascore import validators, wire
from mascore.bus import open_bus
from mascore.security import Security, agent_identity, security_options
from mascore.status import check_status_path, open_status
from mascore.clock import ScenarioClock, check_epoch
from mascore.errors import ConfigError
from mascore.node import Node
from netem.wiring import Wiring, build_wiring, time_grid

__all__ = ["RunConfig", "AgentRuntime", "COUNTER_EVERY", "load_agent", "main",
           "percentiles_ms"]

#: GIL switch interval while the daemon runs (seconds; CPython's default is 0.005).
SWITCH_INTERVAL = 0.0005


@dataclass(frozen=True)
class RunConfig:
    """Everything ``agentd run`` needs; an invalid one cannot be made (:class:`ConfigError`).

    Attributes
    ----------
    scenario : str
        Scenario file.
    agent : int
        Agent id (0 = leader).
    gains : str or None
        Gains file (required for followers).
    run_id : str
        Run id (part of every key and envelope).
    epoch_ns : int or None
        Wall-clock ns of scenario time 0, shared by the run.
    epoch_file : str or None
        Instead of ``epoch_ns``: wait (after the imports, the session and the
        gains are ready) until this file exists and read the epoch from it, a
        start barrier for launchers (write it atomically: temp file + rename).
    time_scale : float
        Scenario seconds per wall second (>= 1).
    connect : tuple of str
        Zenoh endpoints to connect to.
    mode : str
        Zenoh mode: ``client`` (default, through a router) or ``peer``.
    listen : tuple of str
        Endpoints to listen on (peer mode).
    tick_hz, publish_hz : float or None
        Loop and publication rates (wall clock); default the scenario's runtime.
    duration : float or None
        Exit at this scenario time; ``None`` runs until SIGINT/SIGTERM.
    rerun_url, rerun_save : str or None
        Rerun gRPC url, or an .rrd file; neither: no logging.
    recording_id : str or None
        The run's recording id (default: the run id).
    stats : str or None
        Write the final counters as JSON here.
    rt_priority : int
        If > 0, run the loop thread under ``SCHED_FIFO`` at this priority (Linux,
        needs CAP_SYS_NICE; refused permission is reported and the loop runs at
        normal priority).  The loop sleeps most of the time (a few % of a core),
        so it cannot starve the host.
    tls_dir : str or None
        The run's certificates (``mascore.security``): TLS with mutual
        authentication to the router; None: plain TCP (insecure mode).
    identity : str or None
        The certificate to use from ``tls_dir`` (default ``agent<agent>``).
    checkpoint_dir : str or None
        Write checkpoints here and restore from them at start (None: none).
    status : str or None
        The status file for the supervisor (:mod:`mascore.status`): the phases
        ``config``, ``ready``, ``running`` (again with ``back`` after a restore)
        and ``done``, and ``FILE.beat``, advanced once per tick (None: none).
    """

    scenario: str
    agent: int
    gains: str | None
    run_id: str
    epoch_ns: int | None
    time_scale: float = 1.0
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    mode: str = "client"
    listen: tuple[str, ...] = ()
    tick_hz: float | None = None
    publish_hz: float | None = None
    duration: float | None = None
    rerun_url: str | None = None
    rerun_save: str | None = None
    recording_id: str | None = None
    stats: str | None = None
    rt_priority: int = 0
    epoch_file: str | None = None
    tel_batch: int = 10
    tls_dir: str | None = None
    identity: str | None = None
    checkpoint_dir: str | None = None
    status: str | None = None

    def __post_init__(self) -> None:
        validators.integer(self.tel_batch, "--tel-batch", minimum=1, maximum=1000)
        check_status_path(self.status)
        validators.run_id(self.run_id, "--run-id")
        self.security()
        validators.time_scale(self.time_scale, "--time-scale")
        check_epoch(self.epoch_ns, self.epoch_file)
        for name in ("tick_hz", "publish_hz", "duration"):
            if getattr(self, name) is not None:
                validators.positive(getattr(self, name), "--" + name.replace("_", "-"))
        validators.choice(self.mode, "--mode", ("client", "peer"))
        if self.mode == "client" and not self.connect:
            raise ConfigError("--connect: a client needs at least one router endpoint")
        if self.rerun_url and self.rerun_save:
            raise ConfigError("--rerun-url, --rerun-save: give one of them")
        if validators.integer(self.rt_priority, "--rt-priority") not in range(100):
            raise ConfigError(f"--rt-priority: must be 0 (off) .. 99, got {self.rt_priority}")
        if self.checkpoint_dir is not None:
            d = Path(validators.string(self.checkpoint_dir, "--checkpoint-dir"))
            if d.exists() and not d.is_dir():
                raise ConfigError(f"--checkpoint-dir: {d} exists and is not a directory")

    def security(self) -> "Security | None":
        """This agent's TLS material (None: insecure); ConfigError for a missing file."""
        return security_options(self.tls_dir, self.identity, agent_identity(self.agent))

    def check(self) -> "RunConfig":
        """The config itself: it was validated when it was made (kept for callers)."""
        return self


def set_realtime(priority: int) -> str | None:
    """SCHED_FIFO for the calling thread; returns an error text instead of raising."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as e:
        return str(e)
    return None


def load_agent(cfg: RunConfig) -> tuple[object, object, Wiring]:
    """Load scenario and gains and build the model; every refusal is a ConfigError.

    Returns
    -------
    (scenario, model, wiring)
        The wiring carries the tick grid (integer ns per tick) the model was built with.
    """
    from scenario import load_scenario

    scn = load_scenario(cfg.scenario)
    tick_hz = cfg.tick_hz or scn.runtime.tick_hz
    publish_hz = cfg.publish_hz or scn.runtime.publish_hz
    if publish_hz > tick_hz:
        raise ConfigError(f"--publish-hz: {publish_hz} exceeds the tick rate {tick_hz}")
    grid = time_grid(tick_hz, publish_hz, cfg.time_scale)
    if cfg.agent != 0 and cfg.agent not in scn.ids:
        ids = ", ".join(str(i) for i in (0, *scn.ids))
        raise ConfigError(f"--agent: {cfg.agent} is not in scenario {scn.name!r} (agents {ids})")
    gains = None
    if cfg.gains is not None:
        if not Path(cfg.gains).is_file():
            raise ConfigError(f"--gains: {cfg.gains}: no such file")
        from design.gains import load_gains

        gains = load_gains(cfg.gains, scn)
    elif cfg.agent != 0:
        raise ConfigError(f"--gains: follower {cfg.agent} needs a gains file")
    model = build_agent(scn, cfg.agent, gains, grid.dt, publish_every=grid.publish_every)
    return scn, model, build_wiring(cfg.run_id, scn.links, grid)


def summary_line(s: dict) -> str:
    """The final counters of :meth:`AgentRuntime.stats` ``s``: the text of the agent's last
    log line."""
    lat = s["lateness_ms"]

    def f(v):
        return "n/a" if v is None else f"{v:.3f}"

    rej = ", ".join(f"{r} {n}" for r, n in s["wire"]["rejected"].items() if n) or "none"
    line = (f"{s['ticks']} ticks to t={s['scenario_time']:.3f} s, "
            f"{s['overruns']} overruns, lateness ms p50 {f(lat['p50'])} p99 {f(lat['p99'])} "
            f"max {f(lat['max'])}; published obs {s['published']['obs']} act "
            f"{s['published']['act']} tel {s['published']['tel']}; accepted "
            f"{s['wire']['accepted']}, rejected {s['wire']['total_rejected']} ({rej}); "
            f"out-of-order samples dropped {sum(s['model']['stale'].values())}; stale ticks "
            f"{sum(s['model'].get('stale_ticks', {}).values())}; "
            f"cpu {100 * (s['cpu_fraction'] or 0):.2f} %; "
            f"rss {s['max_rss_mb']:.0f} MB")
    if s.get("handler_errors"):
        line += f"; {s['handler_errors']} handler errors (see the log)"
    if s.get("host_steal_fraction") is not None:
        line += f"; host steal {100 * s['host_steal_fraction']:.1f} %"
    if "rerun" in s:
        r = s["rerun"]
        line += (f"; rerun {r['records']} records ({r['dropped']} dropped), loop "
                 f"{r['loop_us_per_publish_tick']:.1f} us, thread {r['thread_us_per_record']:.1f} us per record")
    return line


def _checkpoints(cfg: RunConfig, scn, model, wiring: Wiring, epoch: int, now_ns: int,
                 node: Node):
    """The checkpoint writer and the checkpoint to restore (None, None without a directory)."""
    if cfg.checkpoint_dir is None:
        return None, None
    ident = Identity(cfg.run_id, int(epoch), cfg.agent, scn.hash, wiring.grid.dt_ns)

    def warn(line: str) -> None:      # the checkpoint's lines name the agent: the node does
        node.warn(line.removeprefix(f"{node.name}: "))

    found = load_checkpoint(cfg.checkpoint_dir, ident, model.layout, warn=warn, now_ns=now_ns)
    try:
        writer = CheckpointWriter(cfg.checkpoint_dir, ident, rotate_first=not found.current_refused,
                                  warn=warn)
    except OSError as e:
        raise ConfigError(f"--checkpoint-dir: {cfg.checkpoint_dir}: {e.strerror or e}") from None
    return writer, found.checkpoint


def main(cfg: RunConfig, out=sys.stdout) -> int:
    """``agentd run``: returns the exit code (2 for refused input)."""
    cfg.check()
    scn, model, wiring = load_agent(cfg)
    status = open_status(cfg.status, f"agent{cfg.agent}")
    try:
        return _main(cfg, scn, model, wiring, status, out)
    finally:
        status.close()


def _main(cfg: RunConfig, scn, model, wiring: Wiring, status, out) -> int:
    """:func:`main` once the scenario is loaded: ``status`` is the node's status file."""
    dt = wiring.grid.dt
    # Zenoh's callback threads must not hold the loop off for CPython's default 5 ms.
    sys.setswitchinterval(SWITCH_INTERVAL)
    node = Node(f"agent {cfg.agent}", status, out)
    if cfg.rt_priority:
        # Before the session opens: Zenoh's threads inherit the policy, so a thread
        # holding the GIL is not preempted by the host's load while the loop waits for
        # it (priority inversion).  The Rerun thread lowers itself back (rrlog).
        err = set_realtime(cfg.rt_priority)
        if err:
            node.warn(f"--rt-priority {cfg.rt_priority}: not applied ({err}); running at normal "
                      "priority")
    rec = None
    logger = None
    rt = None
    with node:
        try:
            if cfg.rerun_url or cfg.rerun_save:
                rec = rrlog.open_recording(cfg.recording_id or cfg.run_id, cfg.rerun_url,
                                           cfg.rerun_save)
                logger = rrlog.BackgroundLogger(rec)
            with open_bus(cfg.connect, cfg.mode, cfg.listen, security=cfg.security()) as bus:
                epoch = node.epoch(cfg.epoch_ns, cfg.epoch_file)
                if epoch is None:
                    return 0
                clock = ScenarioClock(epoch, cfg.time_scale)
                writer, restored = _checkpoints(cfg, scn, model, wiring, epoch, clock.now_ns(),
                                                node)
                rt = AgentRuntime(model, bus, clock, wiring, logger, tel_batch=cfg.tel_batch,
                                  checkpoints=writer,
                                  checkpoint_every=checkpoint_every(scn.runtime.checkpoint_period,
                                                                    dt))
                if restored is not None:
                    rt.restore(restored)

                    def on_rejoin(t0: float, t1: float) -> None:
                        node.running(back=float(t1), restored=float(t0))
                        node.say(f"restored checkpoint t={t0:.3f} (scenario s), rejoined at "
                                 f"t={t1:.3f}")

                    rt.on_rejoin = on_rejoin
                rt.stop_requested = node.stop
                rt.beat = status.beat
                try:
                    bus.declare_token(wire.alive_key(cfg.run_id, cfg.agent))
                    rt.declare_publishers()
                    rt.subscribe()
                    kind = "leader" if cfg.agent == 0 else "follower"
                    node.say(f"up ({kind} of {scn.name!r}, run {cfg.run_id}, tick "
                             f"{1 / (dt / cfg.time_scale):g} Hz, dt {dt:g} s scenario, publish "
                             f"every {model.publish_every} ticks, in-links "
                             f"{list(model.in_links)})")
                    node.freeze()
                    late = clock.now()
                    if late > 0 and restored is None:
                        node.warn(f"started {late:.3f} s (scenario) after the epoch: the model "
                                  "is fast-forwarded open loop from t = 0")
                        node.running(late=float(late))
                    elif restored is not None:
                        # not "running" until the restored model has caught up: on_rejoin
                        # writes it with the rejoin and the checkpoint's times, so that the
                        # supervisor never takes the start of the catch-up for the return
                        node.status.phase("restoring")
                    else:
                        node.running()
                    rt.run_loop(cfg.duration)
                finally:
                    rt.close()
                    if writer is not None:
                        writer.close()
        finally:
            if logger is not None:
                logger.close()
    stats = rt.stats()
    node.say(summary_line(stats))
    if cfg.stats:
        Path(cfg.stats).write_text(json.dumps(stats, indent=1) + "\n")
    status.phase("done")
    return 0
