"""``netem``: run the delay proxy for a scenario, or stress-test it on its own.

::

    netem run SCENARIO --run-id ID --epoch-ns NS --time-scale S [--connect tcp/127.0.0.1:7447]
              [--shard K/N] [--trace FILE] [--rerun-url URL | --rerun-save FILE]
              [--recording-id ID] [--stats-period S]
    netem stress [--links N] [--rate HZ] [--payload BYTES] [--profile SPEC] [--duration S]
                 [--jitter JSON] [--loss JSON] [--duplicate P] [--ordering exact|fifo]
                 [--shards N] [--budget-p99-ms MS] [--no-floor] [--budget-ratio R]
                 [--ceiling [--ceiling-from HZ] [--ceiling-p99-ms MS]] ...
    netem links SCENARIO            # print the parsed link table (JSON) and exit
    netem admin --run-id ID [--connect EP] [--tls-dir DIR [--identity operator]]
                get | set_profile LINK PROFILE_JSON | set_link LINK TABLE_JSON | fault FAULT_JSON
                                    # query or change a running proxy's links, or add a
                                    # network fault to its schedule (the operator)

``run`` and ``admin`` take ``--tls-dir DIR`` (the run's certificates, ``agentd
certs``): TLS with mutual authentication to the router, as identity ``netem``
(``run``) or ``operator`` (``admin``) unless ``--identity`` says otherwise.  In
secure mode only the ``operator`` identity may query the admin queryable: the
router drops anyone else's query, and ``admin`` then gets no reply (exit 1).

Exit codes: 0 ok, 1 stress budget broken, runtime failure, or (admin) no reply or a
refused request, 2 bad input.

Length: over the project's ~400-line guide because it holds the argparse of
every netem command (run, links, stress, admin) and the run command's config
record; the commands' work is in their modules.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pathlib
import sys
import time
from dataclasses import dataclass

from mascore import validators
from mascore.clock import check_epoch
from mascore.errors import ConfigError, MasError
from mascore.status import STATUS_HELP, check_status_path, open_status
from netem.admin import admin_request

__all__ = ["cli", "NetemRunConfig", "run_main", "links_main", "admin_main", "admin_request"]

DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)


@dataclass(frozen=True)
class NetemRunConfig:
    """Everything ``netem run`` needs (validated on construction).

    Attributes
    ----------
    scenario : str or path
        The scenario file (its links and ``[runtime]``).
    run_id : str
        The run id.
    epoch_ns : int
        Wall-clock ns of scenario time 0.
    time_scale : float
        Scenario seconds per wall second (>= 1).
    connect : tuple of str
        Zenoh router endpoints.
    shard : str
        ``K/N``: serve the links whose receiver ``dst % N == K``.
    trace : str, optional
        Per-release CSV trace.
    rerun_url, rerun_save, recording_id, app_id : str, optional
        Rerun logging (a viewer's URL or an .rrd file; neither: none).
    stats_period : float
        Wall seconds between stats publications.
    duration : float, optional
        Stop after this many wall seconds (None: at SIGINT/SIGTERM).
    rt_priority, nice : int
        Scheduling of the proxy's threads (0: unchanged).
    spin_us : float, optional
        Fixed spin window before each release (None: adaptive).
    receive : str
        ``callback`` or ``channel`` (:class:`netem.proxy.ProxyConfig`).
    tls_dir, identity : str, optional
        The run's certificates and whose (default ``netem``): TLS with mutual
        authentication; None: plain TCP (insecure).
    status : str, optional
        The status file for the supervisor (:mod:`mascore.status`): phases
        ``config``, ``listening`` (with ``listen``), ``ready``, ``running`` (with
        ``back``, scenario s) and ``done``; ``FILE.beat`` is advanced by the release
        thread, at least every 0.1 s.

    Raises
    ------
    ConfigError
        One line naming the option.
    """

    scenario: str | pathlib.Path
    run_id: str
    epoch_ns: int
    time_scale: float = 1.0
    connect: tuple[str, ...] = DEFAULT_CONNECT
    shard: str = "0/1"
    trace: str | None = None
    rerun_url: str | None = None
    rerun_save: str | None = None
    recording_id: str | None = None
    app_id: str = "mas"
    stats_period: float = 1.0
    duration: float | None = None
    rt_priority: int = 0
    nice: int = 0
    spin_us: float | None = None
    receive: str = "callback"
    tls_dir: str | None = None
    identity: str | None = None
    listen: tuple[str, ...] = ()
    access_control: str | None = None
    epoch_file: str | None = None
    status: str | None = None

    def __post_init__(self) -> None:
        validators.run_id(self.run_id, "--run-id")
        check_status_path(self.status)
        if self.access_control is not None and not self.listen:
            raise ConfigError("--access-control: only for a netem that is the router (--listen)")
        if self.listen and self.shard != "0/1":
            raise ConfigError("--listen: a netem that is the router serves every link "
                              "(--shard 0/1); with several shards run a separate router")
        if self.epoch_file is not None:      # the epoch comes from the file (epoch_ns 0)
            check_epoch(self.epoch_ns or None, self.epoch_file)
        self.security()
        validators.time_scale(self.time_scale, "--time-scale")
        if not -20 <= self.nice <= 19:
            raise ConfigError(f"--nice: must be in -20..19, got {self.nice}")
        if not 0 <= self.rt_priority <= 99:
            raise ConfigError(f"--rt-priority: must be 0 (off) .. 99, got {self.rt_priority}")
        if self.spin_us is not None and not 0 <= self.spin_us <= 100_000:
            raise ConfigError(f"--spin-us: must be in 0..100000, got {self.spin_us}")
        if not self.stats_period > 0:
            raise ConfigError(f"--stats-period: must be > 0, got {self.stats_period}")
        if self.rerun_url and self.rerun_save:
            raise ConfigError("--rerun-url, --rerun-save: give one of them")
        if self.trace is not None:
            parent = pathlib.Path(self.trace).resolve().parent
            if not parent.is_dir() or not os.access(parent, os.W_OK):
                raise ConfigError(
                    f"--trace: cannot write {self.trace!r}: no writable directory {str(parent)!r}")

    def security(self):
        """netem's TLS material (a :class:`mascore.security.Security`, None: insecure)."""
        from mascore.security import NETEM, security_options

        return security_options(self.tls_dir, self.identity, NETEM)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "NetemRunConfig":
        """The parsed ``netem run`` command line (the CLI boundary)."""
        return cls(
            scenario=args.scenario, run_id=args.run_id,
            epoch_ns=(args.epoch_ns if args.epoch_ns is not None
                      else 0 if args.epoch_file else time.time_ns()),
            time_scale=args.time_scale,
            connect=_connect_list(args.connect, args.tls_dir is not None),
            shard=args.shard, trace=args.trace, rerun_url=args.rerun_url,
            rerun_save=args.rerun_save, recording_id=args.recording_id, app_id=args.app_id,
            stats_period=args.stats_period, duration=args.duration,
            rt_priority=args.rt_priority, nice=args.nice, spin_us=args.spin_us,
            receive=args.receive, tls_dir=args.tls_dir, identity=args.identity,
            listen=tuple(args.listen or ()), access_control=args.access_control,
            epoch_file=args.epoch_file, status=args.status)


def _release_grid(scn, time_scale: float) -> tuple[int, int]:
    """The release grid of paper links (period, offset; scenario ns), as the agents'."""
    from netem.wiring import time_grid

    g = time_grid(scn.tick_hz, scn.publish_hz, time_scale)
    return g.release_ns, g.release_offset_ns


def _rerun_sink(cfg: NetemRunConfig, sink_type):
    try:
        return sink_type(cfg.app_id, cfg.recording_id, url=cfg.rerun_url, save=cfg.rerun_save)
    except Exception as exc:  # a malformed URL or an unwritable file
        opt = "--rerun-url" if cfg.rerun_url else "--rerun-save"
        raise ConfigError(f"{opt}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
                          ) from None


def run_main(cfg: NetemRunConfig, out=sys.stdout) -> int:
    """Run the proxy until SIGINT/SIGTERM (or ``cfg.duration`` wall seconds); print a summary."""
    from netem.config import load_config, parse_shard

    scn = load_config(cfg.scenario)
    k_n = parse_shard(cfg.shard)
    status = open_status(cfg.status, "netem" if k_n[1] == 1 else f"netem{k_n[0]}")
    try:
        return _run(cfg, scn, k_n, status, out)
    finally:
        status.close()


def _run(cfg: NetemRunConfig, scn, k_n, status, out) -> int:
    """:func:`run_main` once the scenario is loaded: ``status`` is the node's status file."""
    from mascore.bus import open_bus
    from mascore.clock import ScenarioClock
    from mascore.node import Node
    from netem.config import shard_links
    from netem.proxy import DelayProxy, ProxyConfig, RerunSink

    proxy_cfg = ProxyConfig(
        run_id=cfg.run_id, shard=k_n, rate_hz=scn.publish_hz, horizon=scn.duration,
        stats_period=cfg.stats_period, trace_path=cfg.trace,
        spin_ns=None if cfg.spin_us is None else int(cfg.spin_us * 1000),
        receive=cfg.receive, base_dir=scn.source.resolve().parent if scn.source else None,
        grid_ns=_release_grid(scn, cfg.time_scale)[0],
        grid_offset_ns=_release_grid(scn, cfg.time_scale)[1])
    mine = shard_links(scn.links, k_n)
    # a 0.1 s slice of the stop request: the main thread only waits
    node = Node("netem", status, out, stop_slice=0.1)
    stop = node.stop
    rerun = None
    with node:
        # A sink now, so that a bad --rerun-url is refused at once; a netem that waits
        # for the epoch (the router of run_cluster.sh) connects once the run begins,
        # when the viewer is surely up.
        if cfg.epoch_file is None and (cfg.rerun_url or cfg.rerun_save):
            rerun = _rerun_sink(cfg, RerunSink)
        if cfg.nice:
            # Linux nice values are per thread: set before Zenoh's threads and the
            # release thread exist, so that they inherit it.
            try:
                os.setpriority(os.PRIO_PROCESS, 0, cfg.nice)
            except OSError as exc:
                node.warn(f"--nice {cfg.nice}: not applied ({exc})")
        if cfg.rt_priority:
            # After Rerun's threads exist, before Zenoh's: the session's threads and the
            # release thread inherit SCHED_FIFO, so a thread holding the GIL is not
            # preempted by the host's load while the release thread waits for it.
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.rt_priority))
            except (AttributeError, OSError) as exc:
                node.warn(f"--rt-priority {cfg.rt_priority}: not applied ({exc}); normal "
                          "priority")
        node.say(f"scenario {scn.name}, shard {cfg.shard}: {len(mine)} of {len(scn.links)} "
                 f"links ({', '.join(l.name for l in mine) or 'none'}), time scale "
                 f"{cfg.time_scale:g}")
        try:
            if cfg.listen:   # netem is the run's router: every client connects to it
                from mascore.security import read_access_control

                acl = (read_access_control(cfg.access_control)
                       if cfg.access_control is not None else None)
                bus = open_bus((), mode="router", listen=cfg.listen,
                               security=cfg.security(), access_control=acl)
                status.phase("listening")
                node.say(f"router listening on {', '.join(cfg.listen)}"
                         + (f", access control {cfg.access_control} ({len(acl['rules'])} "
                            "rules, default deny)" if acl else ""))
            else:
                bus = open_bus(cfg.connect, security=cfg.security())
        except ConfigError as exc:  # no router there, or the address is taken: the one-line
            print(f"netem: {exc}", file=sys.stderr, flush=True)     # refusal of a start-up
            return 1
        epoch_ns = node.epoch(None if cfg.epoch_file else int(cfg.epoch_ns), cfg.epoch_file,
                              name_file=False)
        if epoch_ns is None:          # stopped before the run began
            bus.close()
            return 0
        clock = ScenarioClock(epoch_ns=epoch_ns, scale=float(cfg.time_scale))
        if rerun is None and (cfg.rerun_url or cfg.rerun_save):
            try:
                rerun = _rerun_sink(cfg, RerunSink)
            except ConfigError:
                bus.close()
                raise
        def announce(text: str) -> None:  # a fault's begin or end, in netem's log
            node.say(text)

        with bus, DelayProxy(mine, proxy_cfg, clock=clock, bus=bus, all_links=scn.links,
                             rerun=rerun, faults=scn.faults, announce=announce,
                             beat=status.beat) as proxy:
            node.freeze()
            proxy.publish_stats()  # announces the shard (stress and monitors wait for it)
            # the supervisor's "back" time of a restarted netem (docs/faults.md): when its
            # subscriptions were declared, before the collection above (which took up to
            # hundreds of ms of wall clock on a loaded host: seconds of scenario time that
            # the prediction counted as an outage while netem was already keeping samples)
            node.running(back=proxy.serving_ns * 1e-9)
            node.say(f"serving at t={proxy.serving_ns * 1e-9:.3f} (scenario s)")
            stop.wait(cfg.duration)   # the main thread only waits: the release thread beats
        node.say(proxy.summary_table())
    status.phase("done")
    return 0


def links_main(scenario: str | pathlib.Path, out=sys.stdout) -> int:
    from netem.config import load_config

    cfg = load_config(scenario)
    json.dump([l.to_table() for l in cfg.links], out, indent=1)
    out.write("\n")
    return 0


def _connect_list(values: list[str] | None, secure: bool = False) -> tuple[str, ...]:
    from mascore.security import default_connect

    return default_connect(values, secure)


# --------------------------------------------------------------------------- admin


def admin_main(run_id: str, request: dict, *, connect: tuple[str, ...] = DEFAULT_CONNECT,
               tls_dir: str | None = None, identity: str | None = None,
               timeout: float = 5.0, out=sys.stdout) -> int:
    """Send one request to every shard's admin queryable; print each reply (JSON lines).

    Returns
    -------
    int
        0 when every reply says ``ok``; 1 when there is no reply (no proxy, or
        the router denied the query: in secure mode only ``operator`` may ask)
        or one refuses the request.
    """
    from mascore import wire
    from mascore.bus import open_bus
    from mascore.security import OPERATOR, security_options

    validators.run_id(run_id, "--run-id")
    if not timeout > 0:
        raise ConfigError(f"--timeout: must be > 0, got {timeout}")
    security = security_options(tls_dir, identity, OPERATOR)
    with open_bus(connect, security=security) as bus:
        replies = bus.query(wire.admin_key(run_id), json.dumps(request).encode(),
                            timeout=timeout)
    if not replies:
        who = f" as {security.identity}" if security is not None else ""
        print(f"netem admin: no reply from mas/{run_id}/netem/admin within {timeout:g} s{who} "
              "(no proxy of that run, or the router denied the query)", file=sys.stderr)
        return 1
    ok = True
    for r in replies:
        try:
            d = json.loads(r)
        except ValueError:
            d = {"ok": False, "error": "reply: not JSON"}
        ok = ok and bool(d.get("ok"))
        print(json.dumps(d), file=out, flush=True)
    return 0 if ok else 1


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="netem", description="Run the delay proxy for a scenario, or stress-test it on "
        "its own.", formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
               "  netem links deploy/scenarios/paper_a.toml\n"
               "  netem stress --links 10 --rate 500 --duration 10\n"
               "  netem admin --run-id ID --connect tls/127.0.0.1:7447 --tls-dir RUN/tls get\n\n"
               "exit codes: 0 ok; 1 a stress budget broken, a runtime failure, or (admin) no "
               "reply or a refused request; 2 bad input")
    from mascore.version import version_action

    p.add_argument("--version", action=version_action("netem"))
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run the delay proxy for a scenario")
    r.add_argument("scenario", help="scenario file (TOML): the links and their delays")
    r.add_argument("--run-id", required=True, help="the run's id (a key chunk)")
    r.add_argument("--epoch-ns", type=int, default=None,
                   help="wall-clock ns of scenario time 0 (default: now)")
    r.add_argument("--epoch-file", metavar="FILE",
                   help="wait until FILE holds the epoch (wall ns) instead (run_cluster.sh's "
                        "start barrier)")
    r.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="be the run's Zenoh router, listening here (one shard, one machine: "
                        "two hops per delayed message instead of four, no router process)")
    r.add_argument("--access-control", metavar="FILE",
                   help="the router's access-control rules (agentd certs writes them), "
                        "with --listen and --tls-dir")
    r.add_argument("--time-scale", type=float, default=1.0,
                   help="scenario seconds per wall second (>= 1, default 1)")
    r.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh router endpoint (repeatable; default tcp/127.0.0.1:7447)")
    r.add_argument("--shard", default="0/1", metavar="K/N",
                   help="serve only the links whose receiver dst %% N == K")
    r.add_argument("--trace", metavar="FILE", help="per-release CSV trace")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--rerun-url", metavar="URL", help="stream to a Rerun viewer (gRPC URL)")
    g.add_argument("--rerun-save", metavar="FILE", help="write a Rerun .rrd file")
    r.add_argument("--recording-id", default=None, help="Rerun recording id (shared by the run)")
    r.add_argument("--app-id", default="mas", help="Rerun application id (default mas, as agentd)")
    r.add_argument("--stats-period", type=float, default=1.0, metavar="S",
                   help="wall seconds between stats publications (default 1)")
    r.add_argument("--rt-priority", type=int, default=0, metavar="P",
                   help="SCHED_FIFO priority P for the proxy's threads (needs CAP_SYS_NICE; "
                        "0 = off, the default)")
    r.add_argument("--nice", type=int, default=0, metavar="N",
                   help="nice value of the proxy's threads (negative needs CAP_SYS_NICE)")
    r.add_argument("--spin-us", type=float, default=None, metavar="US",
                   help="spin this long before each release (default: adaptive, 20..50)")
    r.add_argument("--receive", choices=("channel", "callback"), default="callback",
                   help="Zenoh receive path: callbacks (default) or a FIFO channel drained by "
                        "a thread")
    r.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S wall seconds (default: run until SIGINT/SIGTERM)")

    r.add_argument("--tls-dir", metavar="DIR",
                   help="the run's certificates: TLS with mutual authentication (default "
                        "identity netem); without it, plain TCP (insecure)")
    r.add_argument("--identity", metavar="NAME", help="whose certificate in --tls-dir")
    r.add_argument("--status", metavar="FILE", help=STATUS_HELP)

    a = sub.add_parser("admin", help="query or change a running proxy's links (the operator)",
                       description="One request to the admin queryable of run ID: get, "
                                   "set_profile LINK PROFILE_JSON, set_link LINK TABLE_JSON or "
                                   "fault FAULT_JSON (a [[faults]] table, scenario seconds; "
                                   "docs/netem.md); prints every shard's reply.")
    a.add_argument("op", metavar="OP", help="get | set_profile | set_link | fault")
    a.add_argument("link", nargs="?", metavar="LINK",
                   help="e.g. obs/2/4 (fault: the fault's table as JSON, e.g. "
                        "'{\"kind\": \"outage\", \"links\": [\"obs/2/3\"], \"start\": 100, "
                        "\"stop\": 130}')")
    a.add_argument("value", nargs="?", metavar="JSON",
                   help='the profile (set_profile) or table keys (set_link), e.g. '
                        '\'{"loss": {"model": "bernoulli", "p": 0.1}}\'')
    a.add_argument("--run-id", required=True, help="the run's id")
    a.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh router endpoint (default tcp/127.0.0.1:7447, tls/... with "
                        "--tls-dir)")
    a.add_argument("--tls-dir", metavar="DIR", help="the run's certificates (secure mode)")
    a.add_argument("--identity", metavar="NAME",
                   help="whose certificate in --tls-dir (default operator)")
    a.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for replies")

    l = sub.add_parser("links", help="print a scenario's parsed link table as JSON")
    l.add_argument("scenario", help="scenario file (TOML)")

    s = sub.add_parser("stress", help="the proxy alone against synthetic traffic")
    _add_stress_arguments(s)
    from mascore.version import subcommand_epilogs

    subcommand_epilogs(sub, {
        "run": "netem run deploy/scenarios/paper_a.toml --run-id r1 --epoch-file runs/r1/epoch "
               "--time-scale 20   (agentd launch starts it)",
        "admin": "netem admin --run-id r1 --connect tls/127.0.0.1:7447 --tls-dir runs/r1/tls "
                 "set_link obs/2/4 '{\"loss\": {\"model\": \"bernoulli\", \"p\": 0.1}}'",
        "links": "netem links deploy/scenarios/paper_a.toml",
        "stress": "netem stress --links 10 --rate 500 --duration 10 --budget-ratio 1.5",
    }, "exit codes: 0 ok; 1 a stress budget broken, a runtime failure, or (admin) no reply or "
       "a refused request; 2 bad input")
    return p


# --------------------------------------------------------------------------- stress


def _add_stress_arguments(p: argparse.ArgumentParser) -> None:
    """The ``stress`` subcommand's options (the fields of :class:`netem.stress.StressConfig`)."""
    from netem.stress.spec import RECEIVE_PATHS

    p.add_argument("--links", type=int, default=10, help="number of links (default 10)")
    p.add_argument("--rate", type=float, default=5000.0,
                   help="messages per second, all links together (default 5000)")
    p.add_argument("--payload", type=int, default=100, help="payload size in bytes (approx.)")
    p.add_argument("--profile", default="sin:0.05,0.02,3",
                   help="delay: constant:V | sin:OFF,AMP,OMEGA[,PHASE] | cos:... | JSON table "
                        "(scenario seconds; default sin:0.05,0.02,3)")
    p.add_argument("--jitter", default=None, metavar="JSON",
                   help='jitter on every link, a link-table jitter as JSON, e.g. '
                        '\'{"dist": "normal", "scale": 0.002}\' (scenario seconds)')
    p.add_argument("--loss", default=None, metavar="JSON",
                   help='loss on every link, a link-table loss as JSON, e.g. '
                        '\'{"model": "bernoulli", "p": 0.1}\' or '
                        '\'{"model": "gilbert", "p_gb": 0.01, "p_bg": 0.3}\'')
    p.add_argument("--duplicate", default=None, metavar="P",
                   help="probability that a message is released twice (every link)")
    p.add_argument("--ordering", default=None, metavar="exact|fifo",
                   help="the links' ordering (default exact)")
    p.add_argument("--duration", type=float, default=10.0,
                   help="wall seconds of traffic (default 10)")
    p.add_argument("--shards", type=int, default=1, help="proxy processes (split by receiver)")
    p.add_argument("--warmup", type=float, default=1.0,
                   help="seconds left out of the error percentiles")
    p.add_argument("--budget-p99-ms", type=float, default=1.0,
                   help="exit 1 if the release error's p99 exceeds this, ms (default 1)")
    p.add_argument("--budget-p50-ms", type=float, default=None,
                   help="exit 1 if the release error's p50 exceeds this, ms")
    p.add_argument("--direct", action="store_true",
                   help="no proxy: measure plain Zenoh pub/sub latency (the floor alone)")
    p.add_argument("--no-floor", action="store_true",
                   help="skip the floor (by default the bare transport at the same rate, links, "
                        "payload and duration is measured in the same run, the publisher "
                        "alternating between the two, and the ratio is reported)")
    p.add_argument("--segment", type=float, default=0.5, metavar="S",
                   help="with the floor, the publisher alternates between the floor and the "
                        "proxy in segments of about S seconds (default 0.5)")
    p.add_argument("--budget-ratio", type=float, default=None, metavar="R",
                   help="exit 1 when the proxy's p99 is above R times the floor's "
                        "(default: not judged)")
    p.add_argument("--ceiling", action="store_true",
                   help="ramp the rate with --shards proxies (doubling from --ceiling-from, then "
                        "bisecting) and report the highest rate sustained and why it stopped")
    p.add_argument("--ceiling-from", type=float, default=1000.0, metavar="HZ",
                   help="the ceiling search's first rate (default 1000)")
    p.add_argument("--ceiling-p99-ms", type=float, default=20.0, metavar="MS",
                   help="a sustained rate's largest p99 (default 20 ms: a backlog)")
    p.add_argument("--port", type=int, default=None,
                   help="the proxy's router port (default: a free one)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="P",
                   help="SCHED_FIFO priority P for the proxies, router, publisher, receiver")
    p.add_argument("--nice", type=int, default=0, metavar="N",
                   help="nice value for the proxies, router, publisher, receiver")
    p.add_argument("--spin-us", type=float, default=None, metavar="US",
                   help="the proxies' --spin-us (default: netem run's)")
    p.add_argument("--receive", choices=RECEIVE_PATHS, default=None,
                   help="the proxies' --receive (default: netem run's)")
    p.add_argument("--json", action="store_true", help="print the result as JSON too")


def _stress_main(args: argparse.Namespace) -> int:
    """``netem stress`` (:func:`netem.stress.command.stress_main`)."""
    from netem.stress.command import stress_main

    return stress_main(args)


# --------------------------------------------------------------------------- entry point


def cli(argv: list[str] | None = None) -> int:
    """Entry point of the ``netem`` console script."""
    args = _build_parser().parse_args(argv)
    level = logging.INFO if args.verbose else logging.WARNING
    if args.cmd == "run":       # a node of the run: its log's format (mascore.logfmt)
        from mascore.logfmt import configure

        configure("netem", level)
    else:
        logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if args.cmd == "run":
            return run_main(NetemRunConfig.from_args(args))
        if args.cmd == "links":
            return links_main(args.scenario)
        if args.cmd == "admin":
            return admin_main(args.run_id, admin_request(args.op, args.link, args.value),
                              connect=_connect_list(args.connect, args.tls_dir is not None),
                              tls_dir=args.tls_dir, identity=args.identity,
                              timeout=args.timeout)
        return _stress_main(args)
    except MasError as exc:
        print(f"netem: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(cli())
