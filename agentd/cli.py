"""``agentd``: the agents' command line (argparse only here; the work is in typed ``main`` functions).

Subcommands register themselves through one small ``_add_<name>(sub)``
function each, so that several modules' commands live side by side.

Exit codes: 0 ok, 1 a gate failed (``compare --rtol``), 2 bad input
(:class:`mascore.errors.ConfigError`), 3 the design cannot proceed.
"""

from __future__ import annotations

import os

# Small matrices everywhere: BLAS threads only add contention (scipy's expm of a
# 2x2 matrix is ~10x slower with OpenBLAS threads on a loaded 2-core host).
# Effective only before numpy is first imported, which importing ``agentd`` does not do.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402

from mascore.errors import MasError  # noqa: E402


def _positive(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s!r}")
    return v


# --------------------------------------------------------------------------- run


def _add_common_net(p) -> None:
    p.add_argument("--run-id", required=True, help="the run's id (a key chunk)")
    p.add_argument("--epoch-ns", type=int,
                   help="wall-clock ns of scenario time 0, shared by every process of the run")
    p.add_argument("--epoch-file",
                   help="instead of --epoch-ns: once ready, wait for this file and read the "
                        "epoch (integer wall ns) from it (a start barrier for launchers)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="scenario seconds per wall second, >= 1 (default 1)")
    p.add_argument("--connect", action="append",
                   help="Zenoh endpoint, repeatable (default tcp/127.0.0.1:7447, "
                        "tls/127.0.0.1:7447 with --tls-dir)")
    p.add_argument("--mode", choices=("client", "peer"), default="client",
                   help="Zenoh mode (default client of a router)")
    p.add_argument("--listen", action="append", default=[], help="endpoint to listen on (peer mode)")
    p.add_argument("--duration", type=_positive, help="exit at this scenario time (scenario seconds)")
    p.add_argument("--rerun-url", help="Rerun gRPC url, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--recording-id", help="the run's Rerun recording id (default: the run id)")
    _add_tls(p, "agent<I> for run, monitor for monitor")
    _add_status(p)


def _add_status(p) -> None:
    from mascore.status import STATUS_HELP

    p.add_argument("--status", metavar="FILE", help=STATUS_HELP)


def _add_tls(p, default_identity: str) -> None:
    p.add_argument("--tls-dir", metavar="DIR",
                   help="the run's certificates (agentd certs): TLS with mutual authentication "
                        "to the router; without it, plain TCP (insecure)")
    p.add_argument("--identity", metavar="NAME",
                   help=f"whose certificate in --tls-dir (default {default_identity})")


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run one agent in real time over Zenoh",
                       description="Run agent I (0 = the leader) of SCENARIO on the wall clock: "
                                   "plant, observer and control law on absolute deadlines, "
                                   "messages over Zenoh, final counters at exit.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--agent", type=int, required=True, help="agent id (0 = leader)")
    p.add_argument("--gains", help="gains file (required for followers)")
    _add_common_net(p)
    p.add_argument("--tick-hz", type=_positive, help="loop rate, wall clock (default: the scenario's)")
    p.add_argument("--publish-hz", type=_positive,
                   help="obs/act/tel rate, wall clock (default: the scenario's)")
    p.add_argument("--rerun-save", help="write the agent's Rerun data to this .rrd instead")
    p.add_argument("--stats", help="write the final counters as JSON to this file")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="run the loop under SCHED_FIFO at this priority (1..99; default 0: off)")
    p.add_argument("--tel-batch", type=int, default=10,
                   help="telemetry rows per message (every row is sent; default 10)")
    p.add_argument("--checkpoint-dir", metavar="DIR",
                   help="write DIR/agent<I>.ckpt every runtime.checkpoint_period scenario "
                        "seconds (atomically, the previous one kept as .ckpt.prev); at start, "
                        "restore the newest usable checkpoint of this run, epoch and agent, "
                        "catch up with no messages and print 'agent I: restored checkpoint "
                        "t=... (scenario s), rejoined at t=...' (default: no checkpoints)")
    p.set_defaults(func=_run_run)


def _common_net_config(a) -> dict:
    """The config fields of the options ``_add_common_net`` adds (run, monitor)."""
    from mascore.security import default_connect

    return dict(scenario=a.scenario, run_id=a.run_id, epoch_ns=a.epoch_ns,
                epoch_file=a.epoch_file, time_scale=a.time_scale,
                connect=default_connect(a.connect, a.tls_dir is not None), mode=a.mode,
                listen=tuple(a.listen), duration=a.duration, rerun_url=a.rerun_url,
                rerun_save=a.rerun_save, recording_id=a.recording_id, tls_dir=a.tls_dir,
                identity=a.identity, status=a.status)


def _node_logging(name: str) -> None:
    """A node's entry point: Python ``logging`` and ``warnings`` in its log's format."""
    from mascore.logfmt import configure

    configure(name)


def _run_run(a) -> int:
    from agentd.daemon import RunConfig, main

    _node_logging(f"agent {a.agent}")

    cfg = RunConfig(
        **_common_net_config(a), agent=a.agent, gains=a.gains, tick_hz=a.tick_hz,
        publish_hz=a.publish_hz, stats=a.stats, rt_priority=a.rt_priority,
        tel_batch=a.tel_batch, checkpoint_dir=a.checkpoint_dir)
    return main(cfg)


# --------------------------------------------------------------------------- monitor


def _add_monitor(sub) -> None:
    p = sub.add_parser("monitor", help="tracking and observer errors of a live run, and its summary",
                       description="Subscribe to every agent's telemetry and netem's stats, "
                                   "compute y_i - y_0 and xi_i - x0, log them to Rerun and write "
                                   "the run summary JSON at --duration or on SIGINT/SIGTERM.")
    p.add_argument("scenario", help="scenario TOML file")
    _add_common_net(p)
    p.add_argument("--summary", required=True, help="where the summary JSON is written")
    p.add_argument("--rerun-save", help="write the monitor's Rerun data to this .rrd instead")
    p.add_argument("--events", help="the supervisor's event log (RUN_DIR/events.jsonl): each "
                                    "event is logged to Rerun and kept in the summary")
    p.add_argument("--faults-executed", help="the kill faults as executed (RUN_DIR/faults.json), "
                                             "read when the summary is written")
    p.add_argument("--rerun-live-url", metavar="URL",
                   help="the live view's Rerun server: one entity per plot, 5 rows per "
                        "scenario second, beside the full series at --rerun-url")
    p.set_defaults(func=_run_monitor)


def _run_monitor(a) -> int:
    from agentd.monitor import MonitorConfig, main

    _node_logging("monitor")

    cfg = MonitorConfig(
        **_common_net_config(a), summary=a.summary, events=a.events,
        faults_executed=a.faults_executed, rerun_live_url=a.rerun_live_url)
    return main(cfg)


# --------------------------------------------------------------------------- simulate


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="run a scenario offline in virtual time",
                       description="Run every agent's model in virtual time with every link "
                                   "delayed by netem's scheduler; write the summary JSON, an "
                                   ".rrd recording and PNG plots.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--gains", help="gains file (default: design the gains now)")
    p.add_argument("--duration", type=_positive, help="scenario seconds (default: the scenario's)")
    p.add_argument("--out", help="output directory (default: ./sim-<scenario name>)")
    p.add_argument("--seed", type=int, help="override the scenario seed (re-derives link seeds)")
    p.add_argument("--tick-hz", type=_positive, help="agent loop rate (default: the scenario's)")
    p.add_argument("--publish-hz", type=_positive, help="message rate (default: the scenario's)")
    p.add_argument("--time-scale", type=_positive, help="scenario seconds per wall second (>= 1)")
    p.add_argument("--ordering", choices=("exact", "fifo"), help="force every link's ordering")
    p.add_argument("--transport", choices=("direct", "wire"), default="direct",
                   help="wire: encode, decode and validate every message as the daemon does")
    p.add_argument("--least-squares", action="store_true",
                   help="accept least-squares regulator solutions (flagged LSQ_APPROX) "
                        "when the regulator equations have no exact solution")
    p.add_argument("--rrd-hz", type=_positive, default=20.0,
                   help="samples per scenario second in the .rrd (default 20)")
    p.add_argument("--no-rrd", action="store_true", help="do not write the .rrd")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (default: a bar on a terminal, else a line "
                        "every 10 s)")
    p.add_argument("--faults-executed", metavar="FILE",
                   help="JSON list of the faults a live run executed, [{\"index\": 0, "
                        "\"kind\": \"kill\", \"target\": \"agent3\", \"at\": 120.0, "
                        "\"back\": 123.4}, ...] (scenario s; back null: never back): each "
                        "kill runs at its measured time, away for back - at (the supervisor "
                        "writes it)")
    p.set_defaults(func=_run_simulate)


def _run_simulate(a) -> int:
    return simulate_main(a.scenario, gains_path=a.gains, duration=a.duration, out_dir=a.out,
                         seed=a.seed, tick_hz=a.tick_hz, publish_hz=a.publish_hz,
                         time_scale=a.time_scale, transport=a.transport, rrd=not a.no_rrd,
                         rrd_hz=a.rrd_hz, plots=not a.no_plots, least_squares=a.least_squares,
                         ordering=a.ordering, faults_executed=a.faults_executed,
                         progress=not a.no_progress)


def simulate_main(scenario_path, *, gains_path=None, duration: float | None = None, out_dir=None,
                  seed: int | None = None, tick_hz: float | None = None,
                  publish_hz: float | None = None, time_scale: float | None = None,
                  transport: str = "direct", rrd: bool = True, rrd_hz: float | None = 20.0,
                  plots: bool = True, least_squares: bool = False, ordering: str | None = None,
                  quiet: bool = False, faults_executed=None, progress: bool = True) -> int:
    """``agentd simulate``: run a scenario offline and write its outputs.

    Loads the scenario, applies the overrides (:mod:`design.transforms`) and
    the executed faults (``faults_executed``, a file:
    :func:`agentd.recovery.read_executed`), loads or designs the gains, runs :func:`agentd.simulate.simulate` and
    writes :func:`agentd.simulate.write_outputs` into ``out_dir`` (default
    ``./sim-<scenario name>``); prints a per-agent summary unless ``quiet``.

    Returns
    -------
    int
        The exit code (0).  Bad input raises :class:`mascore.errors.ConfigError`
        (exit 2); a design that cannot proceed raises the design's errors (exit 3).
    """
    from pathlib import Path

    from agentd.simulate import config_from_scenario, simulate, write_outputs
    from scenario import load_scenario
    from design.transforms import with_ordering, with_seed

    scn = load_scenario(scenario_path)
    if least_squares:
        scn = scn.with_design(least_squares=True)
    if seed is not None:
        scn = with_seed(scn, seed)
    if ordering is not None:
        scn = with_ordering(scn, ordering)
    if faults_executed is not None:
        from agentd.recovery import read_executed

        scn = scn.replace(faults=read_executed(faults_executed, scn.faults))
    cfg = config_from_scenario(scn, duration=duration, tick_hz=tick_hz, publish_hz=publish_hz,
                               time_scale=time_scale, transport=transport, record_links=rrd)
    if gains_path:
        from design.gains import load_gains

        gains = load_gains(gains_path, scn)
    else:
        from design.api import design_scenario

        gains = design_scenario(scn)
    from mascore.progress import Progress

    bar = Progress(f"simulate {scn.name}", 1, quiet=quiet or not progress)

    def tick(done: int, total: int) -> None:
        bar.total = max(1, total)
        bar.update(done)

    res = simulate(scn, gains, cfg, progress=tick)
    bar.done()
    out = Path(out_dir) if out_dir else Path("sim-" + scn.name)
    files = write_outputs(res, out, rrd=rrd, plots=plots, rrd_hz=rrd_hz)
    if not quiet:
        _print_simulation(res, files)
    return 0


def _print_simulation(res, files: dict[str, str]) -> None:
    """The run in a few lines: rates, per-agent RMS tracking per phase, the files written."""
    cfg, sim = res.config, res.stats["simulation"]
    print(f"{res.scenario.name}: {cfg.duration:g} s simulated in {res.wall_s:.2f} s wall "
          f"({sim['ticks']} ticks x {sim['agents']} agents, dt {cfg.dt:g} s, "
          f"publish every {cfg.publish_every} ticks)")
    for i, ag in res.summary["agents"].items():
        rms = ", ".join(f"{p['start']:g}-{p['stop']:g}: {_three_digits(p['rms_tracking'])}"
                        for p in ag["phases"])
        print(f"  agent {i}: rms tracking [{rms}]  final {_three_digits(ag['final_tracking'])}"
              + ("" if ag["finite"] else "  DIVERGED"))
    for r in res.stats.get("kills", ()):
        what = (f"away until {r['back']:.3f}, restored from checkpoint t={r['checkpoint_t']:.3f}, "
                f"{r['lost']} deliveries lost" if r["checkpoint_t"] is not None and
                not r["skipped"] else ("skipped: already away" if r["skipped"]
                                       else "after the end of the run"))
        print(f"  kill agent{r['agent']} @{r['at']:.3f} (fault {r['index']}): {what}")
    for k, v in files.items():
        print(f"  {k}: {v}")


def _three_digits(v) -> str:
    """``v`` to 3 significant digits, ``-`` for None (a phase without samples)."""
    return "-" if v is None else f"{v:.3g}"


# --------------------------------------------------------------------------- compare


def _add_compare(sub) -> None:
    p = sub.add_parser("compare", help="compare two run summaries per agent and phase",
                       description="Report the difference of two mas-summary files (e.g. a live "
                                   "run and its simulation) per agent and phase.")
    p.add_argument("a", help="first summary JSON (e.g. the simulation)")
    p.add_argument("b", help="second summary JSON (e.g. the live run)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--rtol", type=float,
                   help="exit 1 if a relative difference of the RMS errors exceeds this")
    p.add_argument("--atol", type=float, default=1e-6,
                   help="absolute floor of the relative difference's denominator (default 1e-6)")
    p.set_defaults(func=_run_compare)


def _run_compare(a) -> int:
    from agentd.compare import main

    return main(a.a, a.b, as_json=a.json, rtol=a.rtol, atol=a.atol)


# --------------------------------------------------------------------------- router


def _add_router(sub) -> None:
    p = sub.add_parser("router", help="the run's Zenoh router (loopback only by default)",
                       description="Run a Zenoh router (router mode from Python, no scouting) "
                                   "until SIGINT/SIGTERM.")
    p.add_argument("--listen", action="append",
                   help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447, "
                        "tls/127.0.0.1:7447 with --tls-dir)")
    p.add_argument("--connect", action="append", default=[],
                   help="another router to connect to (one router per site), repeatable")
    _add_tls(p, "router")
    p.add_argument("--access-control", metavar="FILE",
                   help="the run's access-control rules (JSON, agentd certs writes it); "
                        "needs --tls-dir")
    _add_status(p)
    p.set_defaults(func=_run_router)


def _run_router(a) -> int:
    from agentd.router import main
    from mascore.security import default_connect

    _node_logging("router")

    return main(listen=default_connect(a.listen, a.tls_dir is not None), connect=a.connect,
                tls_dir=a.tls_dir, identity=a.identity, access_control=a.access_control,
                status=a.status)


# --------------------------------------------------------------------------- probe


def _add_probe(sub) -> None:
    p = sub.add_parser("probe", help="measure a router's transport and choose a time scale",
                       description="Publish the run's message pattern through the router for "
                                   "a few seconds, time every hop, and print the largest time "
                                   "scale the host holds (the last line of stdout; the figures "
                                   "on stderr).  deploy/run_cluster.sh --time-scale auto runs it.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--run-id", required=True, help="the run's id (a key chunk)")
    p.add_argument("--connect", action="append",
                   help="the router, repeatable (default tcp/127.0.0.1:7447, "
                        "tls/127.0.0.1:7447 with --tls-dir)")
    p.add_argument("--seconds", type=_positive, default=2.0,
                   help="how long to probe, wall seconds (default 2)")
    _add_tls(p, "prober")
    p.set_defaults(func=_run_probe)


def _run_probe(a) -> int:
    from agentd.probe import main
    from mascore import validators
    from mascore.security import default_connect

    validators.run_id(a.run_id, "--run-id")
    return main(a.scenario, a.run_id, default_connect(a.connect, a.tls_dir is not None),
                tls_dir=a.tls_dir, identity=a.identity, seconds=a.seconds)


# --------------------------------------------------------------------------- certs


def _add_certs(sub) -> None:
    p = sub.add_parser("certs", help="a run's CA, certificates and router access control",
                       description="Create a new certificate authority for one run, one "
                                   "certificate per process (router, agent<i>, netem, monitor, "
                                   "viewer, operator; files mode 0600), and the router's "
                                   "access-control rules for the run (access_control.json) "
                                   "and the run id they are for (run_id). "
                                   "The CA's private key is not kept.")
    p.add_argument("scenario", help="scenario TOML file (its agent ids)")
    p.add_argument("--run-id", required=True, help="the run's id (the rules name its keys)")
    p.add_argument("--tls-dir", required=True, metavar="DIR", help="where the files go")
    p.add_argument("--router-host", action="append", metavar="HOST",
                   help="an address clients reach the router at, repeatable "
                        "(default 127.0.0.1, ::1 and localhost)")
    p.add_argument("--days", type=int, default=7, help="validity (default 7 days)")
    p.add_argument("--extra-identity", action="append", default=[], metavar="NAME",
                   help="one more certificate of the run's CA with no rights at all (drills "
                        "and tests: a stranger the router authenticates and denies), repeatable")
    p.add_argument("--probe", action="append", default=[], metavar="NAME",
                   help="one more certificate that may only subscribe to the delayed link keys "
                        "(a measuring subscriber: bench/bench_footprint.py), repeatable")
    p.set_defaults(func=_run_certs)


def _run_certs(a) -> int:
    from pathlib import Path

    from scenario import load_scenario
    from mascore import security as sec
    from mascore.validators import run_id

    run_id(a.run_id, "--run-id")
    if not 1 <= a.days <= 3650:
        from mascore.errors import ConfigError

        raise ConfigError(f"--days: must be 1..3650, got {a.days}")
    scn = load_scenario(a.scenario)
    agents = (0, *scn.ids)
    hosts = tuple(a.router_host or sec.DEFAULT_ROUTER_HOSTS)
    names = sec.run_identities(agents)
    for extra in (*a.extra_identity, *a.probe):
        if extra in names or not extra.replace("-", "").replace("_", "").isalnum():
            from mascore.errors import ConfigError

            raise ConfigError(f"--extra-identity: {extra!r} is taken or not a plain name")
    names += (*a.extra_identity, *a.probe)
    sec.make_run_pki(a.tls_dir, names, router_hosts=hosts, run_id=a.run_id, days=a.days)
    acl = sec.write_access_control(f"{a.tls_dir}/access_control.json",
                                   sec.router_access_control(a.run_id, agents,
                                                             probes=tuple(a.probe)))
    sec.write_private(Path(a.tls_dir) / "run_id", f"{a.run_id}\n".encode())
    print(f"certs: a new CA and {len(names)} certificates in {a.tls_dir} "
          f"(router named {', '.join(hosts)}); access control {acl}", flush=True)
    return 0


# --------------------------------------------------------------------------- viewer


def _add_viewer(sub) -> None:
    p = sub.add_parser("viewer", help="the run's Rerun sink: gRPC server, recording, viewer",
                       description="Start the Rerun gRPC server every process logs into, record "
                                   "everything to --save, send the blueprint, and serve the web "
                                   "viewer (web) or open the desktop viewer (native).")
    p.add_argument("scenario", help="scenario TOML file (the blueprint is laid out from it)")
    p.add_argument("--viewer", dest="mode", choices=("native", "web", "none"), default="none",
                   help="web: serve the web viewer; native: open the desktop viewer; none: "
                        "record only (default; the option is named as run_cluster.sh's)")
    p.add_argument("--mode", dest="mode", choices=("native", "web", "none"),
                   help=argparse.SUPPRESS)     # the former name, kept
    p.add_argument("--recording-id", required=True, help="the run's recording id")
    p.add_argument("--save", required=True, help=".rrd file that records everything")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--grpc-port", type=int, default=9876, help="gRPC port (default 9876)")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument("--live-port", type=int,
                   help="serve the live view (agentd monitor --rerun-live-url) on this port and "
                        "show it in the viewer (default: the viewer shows the full stream)")
    p.add_argument("--run-info", help="markdown file shown in the Run tab")
    p.add_argument("--duration", type=float,
                   help="scenario seconds the plots span (default: the scenario's)")
    _add_status(p)
    p.set_defaults(func=_run_viewer)


def _run_viewer(a) -> int:
    from pathlib import Path

    from agentd.viewer import ViewerConfig, main

    _node_logging("viewer")
    info = ""
    if a.run_info:
        try:
            info = Path(a.run_info).read_text()
        except OSError as e:
            from mascore.errors import ConfigError

            raise ConfigError(f"--run-info: {e}") from None
    cfg = ViewerConfig(mode=a.mode, recording_id=a.recording_id, save=Path(a.save), host=a.host,
                       grpc_port=a.grpc_port, web_port=a.web_port, live_port=a.live_port,
                       run_info=info, duration=a.duration, status=a.status)
    return main(a.scenario, cfg)


# --------------------------------------------------------------------------- launch

_LAUNCH_EPILOG = """\
examples:
  %(prog)s                                   the paper's run (a), 400 s at time scale 1
  %(prog)s --time-scale 20 --viewer web      20x faster, the web viewer on port 9090
  %(prog)s deploy/scenarios/paper_b.toml --plan     print the run plan, start nothing

exit codes: 0 the run matches its offline prediction (or --no-compare); 1 a start-up or
process failure; 2 bad options or input; 3 no match although the host kept up; 4 no match
and the host did not keep up (the last line names the time scale that would hold);
130 interrupted (Ctrl-C)."""


def _add_launch(sub) -> None:
    import os

    p = sub.add_parser(
        "launch", help="one command to a live run: every process, supervised, then the verdict",
        prog=os.environ.get("MAS_LAUNCH_PROG", "agentd launch"),
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_LAUNCH_EPILOG,
        description="Router, netem, leader, followers, monitor and the Rerun sink from one "
                    "declared plan, supervised (restarts, scheduled kills, a watchdog), then "
                    "the monitor's summary, the offline prediction with every fault the run "
                    "met, and the verdict.  Every run writes into its run directory: "
                    "logs/<process>.log, recording.rrd, summary.json, simulation/, "
                    "comparison.txt, events.jsonl, faults.json, plan.json.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario file (default deploy/scenarios/paper_a.toml)")
    p.add_argument("--time-scale", default="1", metavar="S",
                   help="scenario seconds per wall second, >= 1 (default 1); auto: the largest "
                        "the host holds, measured first by a 2 s probe of a router configured "
                        "as the run's (agentd probe; at most 20)")
    p.add_argument("--duration", metavar="T",
                   help="scenario seconds to run (default: the scenario's runtime.duration)")
    p.add_argument("--viewer", metavar="MODE",
                   help="native | web | none (default native with a display, else none); every "
                        "mode records RUN_DIR/recording.rrd")
    p.add_argument("--run-dir", metavar="DIR",
                   help="where logs, recording and summaries go (default runs/<time>); a "
                        "directory that holds a run already is refused")
    p.add_argument("--overwrite", action="store_true", help="replace the run in --run-dir")
    p.add_argument("--gains", metavar="FILE",
                   help="gains file: used as it is, refused (exit 2) when missing, corrupt or "
                        "computed for another scenario; default runs/gains/<scenario>.json, a "
                        "cache computed with `design gains` when missing or stale")
    p.add_argument("--listen", default="127.0.0.1", metavar="ADDR",
                   help="address the router, the Rerun gRPC server and the web viewer bind "
                        "(default 127.0.0.1: nothing listens beyond loopback)")
    p.add_argument("--router-port", default="7447", metavar="P",
                   help="Zenoh router port (default 7447)")
    p.add_argument("--grpc-port", default="9876", metavar="P",
                   help="Rerun gRPC port (default 9876)")
    p.add_argument("--web-port", default="9090", metavar="P",
                   help="Rerun web viewer port (default 9090)")
    p.add_argument("--live-port", metavar="P",
                   help="the live view's Rerun server, which the viewer shows (default: a "
                        "free port; give it on every machine of a split run)")
    p.add_argument("--connect", metavar="EP",
                   help="use this Zenoh router (e.g. tcp/10.0.0.5:7447) instead of starting one")
    p.add_argument("--mesh", action="append", default=[], metavar="EP",
                   help="the router this machine starts also connects to this router of "
                        "another machine (one router per machine, docs/deploy.md); repeatable")
    p.add_argument("--netem-shard", metavar="K/N",
                   help="this machine's netem serves shard K of N: the links into agents "
                        "i %% N == K (one shard per machine, beside its router)")
    p.add_argument("--roles", default="all", metavar="LIST",
                   help="start only these processes (several machines, docs/deploy.md): "
                        "comma-separated from router, viewer, netem, monitor, agents, or agent "
                        "ids (0 = leader); default all")
    p.add_argument("--run-id", metavar="ID",
                   help="the run's id (default: generated; give the same on every machine)")
    p.add_argument("--epoch-ns", metavar="NS",
                   help="the run's epoch, wall-clock ns (default: now + --start-delay)")
    p.add_argument("--rerun-url", metavar="URL",
                   help="log to this Rerun gRPC server instead of starting one")
    p.add_argument("--start-delay", metavar="S",
                   help="fix the epoch S wall seconds after launch (default: a start barrier, "
                        "the epoch set once every process is ready)")
    p.add_argument("--no-compare", dest="compare", action="store_false",
                   help="skip the offline simulation and the comparison at the end")
    p.add_argument("--tolerance", default="0.05", metavar="R",
                   help="the verdict: the live run matches the prediction when the worst "
                        "relative difference of its RMS errors is <= R (default 0.05)")
    p.add_argument("--keep-viewer", action="store_true",
                   help="after the run, keep the viewer serving until Ctrl-C (default when the "
                        "viewer is native or web and stdin is a terminal)")
    p.add_argument("--netns-plan", metavar="FILE",
                   help="start every process in its network namespace (deploy/netns/up.sh)")
    p.add_argument("--rt-priority", default="0", metavar="P",
                   help="run netem and the agents under SCHED_FIFO at priority P (1..99; needs "
                        "root or CAP_SYS_NICE; default 0: normal priority)")
    p.add_argument("--tls-dir", metavar="DIR",
                   help="the run's certificates, made beforehand by `agentd certs` (several "
                        "machines: the same files on each, docs/security.md); default: a new "
                        "CA and certificates in RUN_DIR/tls")
    p.add_argument("--insecure", action="store_true",
                   help="no TLS, no authentication, no access control (plain TCP); default: "
                        "secure mode")
    p.add_argument("--restart", metavar="POLICY",
                   help="restart policy of every process: never | on-failure | always "
                        "(default: the scenario's [runtime.supervision]; docs/faults.md)")
    p.add_argument("--restart-limit", metavar="N",
                   help="restarts per process before the run gives up (default: the "
                        "scenario's, 5)")
    p.add_argument("--watchdog", metavar="S",
                   help="wall seconds without a heartbeat before a running process is declared "
                        "hung, killed and restarted (default: the scenario's, 1; 0: off)")
    p.add_argument("--plan", action="store_true",
                   help="print the run plan (JSON: every process, its command, restart policy, "
                        "readiness, stop order and watchdog; the ports and paths) and start "
                        "nothing")
    p.error = lambda msg: _one_line_error(p, msg)
    p.set_defaults(func=_run_launch, parser=p)


def _one_line_error(p, msg: str):
    """A bad option: one line naming it, exit 2 (no usage dump)."""
    m = re.match(r"unrecognized arguments: (\S+)", msg)
    if m:
        msg = f"{m.group(1)}: unknown option (see --help)"
    m = re.match(r"argument (\S+?)(/\S+)?: expected one argument", msg)
    if m:
        msg = f"{m.group(1)}: missing value"
    print(f"{p.prog}: {msg}", file=sys.stderr)
    sys.exit(2)


def _run_launch(a) -> int:
    from agentd.control.launch import DEFAULT_SCENARIO, main, options

    try:
        opts = options(
            scenario=a.scenario or str(DEFAULT_SCENARIO), time_scale=a.time_scale,
            duration=a.duration, viewer=a.viewer, run_dir=a.run_dir, overwrite=a.overwrite,
            gains=a.gains, listen=a.listen, router_port=a.router_port, grpc_port=a.grpc_port,
            web_port=a.web_port, live_port=a.live_port, connect=a.connect, roles=a.roles,
            run_id=a.run_id,
            epoch_ns=a.epoch_ns, rerun_url=a.rerun_url, start_delay=a.start_delay,
            compare=a.compare, tolerance=a.tolerance, keep_viewer=a.keep_viewer,
            netns_plan=a.netns_plan, rt_priority=a.rt_priority, tls_dir=a.tls_dir,
            insecure=a.insecure, restart=a.restart, restart_limit=a.restart_limit,
            watchdog=a.watchdog, plan=a.plan, mesh=tuple(a.mesh), netem_shard=a.netem_shard)
    except MasError as exc:
        _one_line_error(a.parser, str(exc))
    return main(opts)


# --------------------------------------------------------------------------- experiment


def _add_experiment(sub) -> None:
    p = sub.add_parser(
        "experiment", help="sweep, map or bisect a scenario, simulated or live",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run an experiment description (docs/experiments.md): every point of its "
                    "axes and every replicate, or a bisection per follower, on the simulate "
                    "or the live backend; write one table row per run and follower, a JSON "
                    "record and a figure.",
        epilog="examples:\n"
               "  agentd experiment deploy/experiments/paper_a_input_delay.toml\n"
               "  agentd experiment EXP.toml --backend live --time-scale 10\n"
               "  agentd experiment EXP.toml --scheduler tcp://host:8786   (a Dask cluster)\n\n"
               "An interrupted experiment started again runs only what is missing.\n"
               "exit codes: 0 ok; 2 bad input (one line naming the field); 130 interrupted")
    p.add_argument("experiment", help="experiment TOML file")
    p.add_argument("--backend", choices=("simulate", "live"),
                   help="default: the description's backend")
    p.add_argument("--out", help="output directory (default: experiments/<name>/<backend>)")
    p.add_argument("--workers", type=int,
                   help="simulate: processes in the local pool (default: every core)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="a Dask distributed scheduler, e.g. tcp://host:8786 (needs the "
                        "cluster extra; live tasks take the worker resource live=1)")
    p.add_argument("--time-scale", type=float, help="scenario seconds per wall second of both backends (>= 1; default: the "
                        "description's)")
    p.add_argument("--points", type=_point_list, metavar="I,J,...",
                   help="only these points of the grid (their index in runs.csv), e.g. a live "
                        "spot-check of a simulated map: the figure shows both")
    p.add_argument("--no-figure", action="store_true", help="do not draw the figure")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_run_experiment)


def _point_list(text: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected indices such as 0,7,14, got {text!r}")
    if any(v < 0 for v in out):
        raise argparse.ArgumentTypeError(f"indices are >= 0, got {text!r}")
    return out


def _run_experiment(a) -> int:
    from agentd.experiment import main

    try:
        return main(a.experiment, backend=a.backend, out=a.out, workers=a.workers,
                    scheduler=a.scheduler, time_scale=a.time_scale, figure=not a.no_figure,
                    progress=not a.no_progress, points=a.points)
    except KeyboardInterrupt:
        print("agentd experiment: interrupted; started again, it runs only what is missing",
              file=sys.stderr)
        return 130


# --------------------------------------------------------------------------- entry point


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="agentd", description="The agents of a run, its monitor, simulation, comparison, "
        "router, certificates, viewer and launcher.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
               "  agentd launch --time-scale 20          a live run (what deploy/run_cluster.sh "
               "runs)\n"
               "  agentd simulate deploy/scenarios/paper_a.toml\n"
               "  agentd compare A.summary.json B.summary.json\n\n"
               "exit codes: 0 ok; 1 a gate failed (compare --rtol) or a run failed; 2 bad input; "
               "3 the design cannot proceed, or (launch) the run does not match its prediction; "
               "4 (launch) no match and the host did not keep up; 130 interrupted")
    from mascore.version import version_action

    parser.add_argument("--version", action=version_action("agentd"))
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_monitor(sub)
    _add_simulate(sub)
    _add_compare(sub)
    _add_router(sub)
    _add_probe(sub)
    _add_certs(sub)
    _add_viewer(sub)
    _add_launch(sub)
    _add_experiment(sub)
    from mascore.version import subcommand_epilogs

    subcommand_epilogs(sub, {
        "run": "agentd run deploy/scenarios/paper_a.toml --agent 1 --gains gains.json "
               "--run-id r1 --epoch-file runs/r1/epoch   (agentd launch starts every agent)",
        "monitor": "agentd monitor deploy/scenarios/paper_a.toml --run-id r1 --epoch-file "
                   "runs/r1/epoch --summary summary.json",
        "simulate": "agentd simulate deploy/scenarios/paper_a.toml --no-rrd",
        "compare": "agentd compare sim/paper-a.summary.json runs/r1/summary.json --rtol 0.05",
        "router": "agentd router --listen tcp/127.0.0.1:7447",
        "probe": "agentd probe deploy/scenarios/paper_a.toml --run-id r1 --connect "
                 "tcp/127.0.0.1:7447",
        "certs": "agentd certs deploy/scenarios/paper_a.toml --run-id r1 --tls-dir runs/r1/tls",
        "viewer": "agentd viewer deploy/scenarios/paper_a.toml --viewer web --recording-id r1 "
                  "--save runs/r1/recording.rrd",
    }, "exit codes: 0 ok; 1 a gate failed (compare --rtol) or a run failed; 2 bad input; 3 the "
       "design cannot proceed; 130 interrupted")
    return parser


def cli(argv: list[str] | None = None) -> int:
    """Console entry point ``agentd``."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:   # reported by the subcommand's parser (launch: one line)
        getattr(args, "parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args) or 0)
    except MasError as exc:
        print(f"agentd {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(cli())
