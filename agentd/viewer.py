"""The run's Rerun sink and the blueprint that lays the recording out.

``agentd viewer SCENARIO --mode native|web|none --recording-id ID --save FILE``
starts the one gRPC server every process of the run logs into
(``rr.connect_grpc("rerun+http://127.0.0.1:9876/proxy")``), records everything
that reaches it into ``FILE`` (in every mode), sends the blueprint, and

- ``web``: serves the Rerun web viewer over HTTP and prints its URL;
- ``native``: spawns the desktop viewer when a display exists (else it says so
  and records only);
- ``none``: records only; open the file later with ``rerun FILE``.

Everything listens on ``--host`` (default 127.0.0.1) only.  The servers are
the ``rerun`` binary shipped with rerun-sdk (``--serve-grpc --bind HOST
--save FILE`` and ``--serve-web --bind HOST``): the SDK's own
``rr.serve_grpc`` binds every interface and cannot record what other
processes send, so it is not used.

Entity paths (timeline ``scenario_time``, seconds)::

    agent/<i>/output/<k>  agent/<i>/state  agent/<i>/observer   (state, observer,
    agent/<i>/input   agent/<i>/applied_input                  input: vectors, one
    agent/<i>/tick_lateness_ms   agent/<i>/missed_deliveries   instance per component)
    agent/<i>/link_age/<src>   (src "act": the follower's own delayed actuation)
    agent/<i>/link_stale       (a vector: one instance per in-link, by source)
    monitor/tracking_error/<i> (a vector)  monitor/tracking_norm/<i>  monitor/observer_error/<i>
    netem/link/<kind>_<src>_<dst>/target_delay | achieved_delay | release_error_p99_ms
    netem/link/<kind>_<src>_<dst>/counters   (a vector: netem.rerunsink.RERUN_COUNTERS)
    run/info                       (this module: a text summary of the run)
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mascore import rerun_api
from mascore.envcheck import warn_if_untested
from mascore.errors import ConfigError
from mascore.logfmt import NodeLog
from mascore.status import NodeStatus, check_status_path, open_status
from mascore.stop import StopRequest

if TYPE_CHECKING:  # pragma: no cover
    from scenario import Scenario

MODES = ("native", "web", "none")
APPLICATION_ID = "mas"
TIMELINE = "scenario_time"


# --------------------------------------------------------------------------
# Entity paths


def link_entity(kind: str, src: int, dst: int) -> str:
    """``netem/link/obs_2_4``: where netem logs link ``kind`` ``src -> dst``."""
    return f"netem/link/{kind}_{src}_{dst}"


#: One colour per agent, in every panel and tab: the leader dark grey, the followers the
#: Tableau 10 palette (matplotlib's default cycle, so the PNG figures agree), cycled.
LEADER_RGB = (64, 64, 64)
FOLLOWER_RGB = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def agent_color(i: int) -> tuple[int, int, int]:
    """The colour of agent ``i`` (0: the leader)."""
    return LEADER_RGB if i == 0 else FOLLOWER_RGB[(i - 1) % len(FOLLOWER_RGB)]


def agent_name(i: int) -> str:
    return "leader" if i == 0 else f"follower {i}"


def shade(rgb: tuple[int, int, int], k: int, n: int) -> tuple[int, int, int]:
    """Component ``k`` of ``n`` of one agent: its colour, darker then lighter, so the
    components of one vector stay apart and still read as that agent."""
    if n <= 1 or k == 0:
        return rgb
    f = (-0.45, 0.45, -0.25, 0.25, -0.6, 0.6)[(k - 1) % 6]
    return tuple(int(round(c + (255 - c) * f if f > 0 else c * (1 + f))) for c in rgb)


def _vector(path: str, labels: list[str], rgb: tuple[int, int, int]):
    return (path, labels, [shade(rgb, k, len(labels)) for k in range(len(labels))])


def series_styles(scenario: "Scenario") -> list[tuple[str, object, object]]:
    """``(entity path, legend name(s), colour(s))`` of every line series the blueprint
    plots: the legends name agents, not entity paths, and an agent has one colour
    everywhere (its components shades of it).  A vector entity has a name and a colour
    per instance."""
    from netem.rerunsink import RERUN_COUNTERS

    ids = agent_ids(scenario)
    q = scenario.leader.C.shape[0]
    n0 = scenario.leader.A.shape[0]
    out = []
    for i in ids:
        c, nm = agent_color(i), agent_name(i)
        out += [(f"agent/{i}/output/{k}", nm, c) for k in range(q)]
        out += [(f"agent/{i}/tick_lateness_ms", nm, c), (f"agent/{i}/missed_deliveries", nm, c)]
        if i == 0:
            out.append(_vector("agent/0/state", [f"x0[{k}]" for k in range(n0)], c))
            continue
        f = next(f for f in scenario.followers if f.id == i)
        n, m = f.A.shape[0], f.B.shape[1]
        out += [_vector(f"agent/{i}/state", [f"x{i}[{k}]" for k in range(n)], c),
                _vector(f"agent/{i}/observer", [f"xi{i}[{k}]" for k in range(n0)], c),
                _vector(f"agent/{i}/input", [f"u{i}[{k}] computed" for k in range(m)], c),
                _vector(f"agent/{i}/applied_input",
                        [f"u{i}[{k}] applied (delayed)" for k in range(m)],
                        shade(c, 1, 2)),
                (f"monitor/tracking_norm/{i}", nm, c), (f"monitor/observer_error/{i}", nm, c),
                _vector(f"monitor/tracking_error/{i}",
                        [f"{nm}: y[{k}] - y0[{k}]" for k in range(q)], c)]
        srcs = sorted(lk.src for lk in scenario.links if lk.kind == "obs" and lk.dst == i)
        if srcs:
            out.append((f"agent/{i}/link_stale", [f"in-link {s}->{i}" for s in srcs],
                        [agent_color(s) for s in srcs]))
    for lk in scenario.links:
        ent = link_entity(lk.kind, lk.src, lk.dst)
        out += [(f"{ent}/target_delay", "target delay (profile)", LEADER_RGB),
                (f"{ent}/achieved_delay", "delay netem achieved", agent_color(lk.dst)),
                (f"{ent}/release_error_p99_ms", "release error p99 (ms)", LEADER_RGB),
                (f"{ent}/counters", list(RERUN_COUNTERS),
                 [FOLLOWER_RGB[k % len(FOLLOWER_RGB)] for k in range(len(RERUN_COUNTERS))]),
                (f"agent/{lk.dst}/link_age/{'act' if lk.kind == 'act' else lk.src}",
                 f"age measured by {agent_name(lk.dst)}", FOLLOWER_RGB[-1])]
    return out


def agent_ids(scenario: "Scenario") -> tuple[int, ...]:
    return (0, *scenario.ids)


# --------------------------------------------------------------------------
# Blueprint


def blueprint(scenario: "Scenario", duration: float | None = None):
    """The run's layout, built from the scenario (agents, outputs and links).

    Tabs: *Consensus* (every agent's output, one plot per output component,
    then the tracking and observer error norms), *Errors* (per follower:
    tracking error per component, observer error), *Delays* (per link:
    netem's target and achieved delay and the receiver's measured age),
    *Network* (netem's counters per link, tick lateness per agent), *Agents*
    (per follower: input and state), *Faults* (the supervisor's and netem's events, the
    stale in-links) and *Run* (the run's parameters).

    Every plot's time axis spans the run, ``[0, duration]`` scenario seconds
    (default the scenario's ``runtime.duration``): a live run fills it from
    the left, and nothing logged before the epoch (negative times) is shown.
    """
    import rerun.blueprint as rrb

    ids = agent_ids(scenario)
    fids = scenario.ids
    q = scenario.leader.C.shape[0]
    # From scenario time 0 to the time cursor: the whole run so far, not what a
    # process logged while waiting for the epoch (negative times).
    T = float(duration if duration is not None else scenario.runtime.duration)
    since_start = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                                       end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    whole_run = rrb.TimeAxis(view_range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
        end=rrb.TimeRangeBoundary.absolute(seconds=T)))

    def plot(name: str, contents) -> "rrb.TimeSeriesView":
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents,
                                  time_ranges=since_start, axis_x=whole_run)

    outputs = [plot(f"output y[{k}]: leader (0) and followers",
                    [f"agent/{i}/output/{k}" for i in ids]) for k in range(q)]
    norms = rrb.Horizontal(
        plot("tracking error |y_i - y_0|", "monitor/tracking_norm/**"),
        plot("observer error |xi_i - x_0|", "monitor/observer_error/**"),
    )
    consensus = rrb.Vertical(rrb.Horizontal(*outputs), norms, row_shares=[3, 2],
                             name="Consensus")

    err_views = [
        plot(f"agent {i}: tracking error y_i - y_0", f"monitor/tracking_error/{i}")
        for i in fids
    ] + [
        plot(f"agent {i}: observer error |xi_i - x_0|", f"monitor/observer_error/{i}")
        for i in fids
    ]
    errors = rrb.Grid(*err_views, grid_columns=max(1, len(fids)), name="Errors")

    delay_views = []
    counter_views = []
    for lk in scenario.links:
        ent = link_entity(lk.kind, lk.src, lk.dst)
        delay_views.append(plot(
            f"{lk.kind} {lk.src}->{lk.dst}: target vs measured delay",
            [f"{ent}/target_delay", f"{ent}/achieved_delay",
             f"agent/{lk.dst}/link_age/{'act' if lk.kind == 'act' else lk.src}"]))
        counter_views.append(plot(
            f"{lk.kind} {lk.src}->{lk.dst}: netem counters",
            [f"{ent}/counters", f"{ent}/release_error_p99_ms"]))
    cols = 4 if len(delay_views) > 6 else 3
    delays = rrb.Grid(*delay_views, grid_columns=cols, name="Delays")
    lateness = plot("tick lateness (ms, wall clock)",
                    [f"agent/{i}/tick_lateness_ms" for i in ids])
    missed = plot("deliveries that missed their tick (count, per receiver)",
                  [f"agent/{i}/missed_deliveries" for i in fids])
    network = rrb.Vertical(rrb.Grid(*counter_views, grid_columns=cols),
                           rrb.Horizontal(lateness, missed), row_shares=[3, 1], name="Network")

    agent_views = []
    for i in fids:
        agent_views.append(plot(f"agent {i}: input u_i (computed) and applied (delayed)",
                                [f"agent/{i}/input", f"agent/{i}/applied_input"]))
        agent_views.append(plot(f"agent {i}: state x_i", f"agent/{i}/state"))
    agents = rrb.Grid(*agent_views, grid_columns=2, name="Agents")
    run = rrb.TextDocumentView(origin="run/info", name="Run")
    # the supervisor's events (starts, exits, restarts, kills) and netem's fault windows,
    # beside each follower's stale in-links (1 past max_age) -- docs/faults.md
    faults = rrb.Vertical(
        rrb.TextLogView(origin="events", name="events: supervisor and netem"),
        plot("stale in-links (1: the held sample is older than max_age)",
             [f"agent/{i}/link_stale" for i in fids]),
        row_shares=[1, 1], name="Faults")

    return rrb.Blueprint(
        rrb.Tabs(consensus, errors, delays, network, agents, faults, run, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rerun_api.time_panel(state="collapsed", timeline=TIMELINE, follow=True),
        auto_views=False,
    )


def live_styles(scenario: "Scenario") -> list[tuple[str, list[str], list]]:
    """Legend names and colours of the live stream's vector entities: an instance per
    agent, named and coloured as in the full recording."""
    from agentd.liveview import live_entities

    ids, fids = agent_ids(scenario), scenario.ids
    q = scenario.leader.C.shape[0]
    out = []
    for ent in live_entities(q):
        who = ids if ent.startswith("live/output/") else fids
        out.append((ent, [agent_name(i) for i in who], [agent_color(i) for i in who]))
    return out


#: Scenario seconds the live view's plots show, up to the time cursor.
LIVE_WINDOW_S = 60.0


def live_blueprint(scenario: "Scenario", duration: float | None = None,
                   window: float = LIVE_WINDOW_S):
    """The live view's layout: what a viewer that renders in software can follow.

    One tab, *Live*: one plot per output component (every agent), the tracking and
    the observer error norms (every follower), each one entity of the live stream
    (:mod:`agentd.liveview`), over the last ``window`` scenario seconds (a strip
    chart: a frame draws the same number of points at t = 30 and at t = 400, where
    plots of the whole run so far take longer to draw the longer the run); then
    the events and the run's parameters.  The full layout (:func:`blueprint`) is the
    recording's: ``rerun runs/<time>/recording.rrd`` after the run, or a second
    viewer on the full stream while it lasts.
    """
    import rerun.blueprint as rrb

    q = scenario.leader.C.shape[0]
    T = float(duration if duration is not None else scenario.runtime.duration)
    w = min(float(window), T)
    last_w = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-w),
                                  end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    axis = rrb.TimeAxis(view_range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-w),
        end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0)))

    def plot(name: str, ent: str):
        return rrb.TimeSeriesView(name=name, origin="/", contents=[ent],
                                  time_ranges=last_w, axis_x=axis)

    outputs = [plot(f"output y[{k}]: leader and followers", f"live/output/{k}")
               for k in range(q)]
    norms = rrb.Horizontal(plot("tracking error |y_i - y_0|", "live/tracking_norm"),
                           plot("observer error |xi_i - x_0|", "live/observer_error"))
    live = rrb.Vertical(rrb.Horizontal(*outputs), norms, row_shares=[3, 2], name="Live")
    events = rrb.TextLogView(origin="events", name="Events")
    run = rrb.TextDocumentView(origin="run/info", name="Run")
    return rrb.Blueprint(
        rrb.Tabs(live, events, run, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rerun_api.time_panel(state="collapsed", timeline=TIMELINE, follow=True),
        auto_views=False,
    )


# --------------------------------------------------------------------------
# The sink


@dataclass(frozen=True)
class ViewerConfig:
    """What ``agentd viewer`` starts.

    Parameters
    ----------
    mode : str
        ``native``, ``web`` or ``none``.
    recording_id : str
        The run's recording id (every process logs into it).
    save : Path
        The .rrd file that records everything the gRPC server receives.
    host : str
        Address every server binds (default loopback only).
    grpc_port, web_port : int
        Ports of the gRPC server (SDKs log into it) and of the web viewer.
    live_port : int or None
        Port of the live view's gRPC server (:mod:`agentd.liveview`), which the viewer
        shows, with :func:`live_blueprint`; None: the viewer shows the full stream.
    run_info : str
        Markdown logged static at ``run/info``.
    status : str or None
        The status file for the supervisor (:mod:`mascore.status`): phases
        ``config``, ``ready``, ``done``, and ``FILE.beat``, advanced by the main
        thread's wait every 0.1 s (None: none).
    """

    mode: str
    recording_id: str
    save: Path
    host: str = "127.0.0.1"
    grpc_port: int = 9876
    web_port: int = 9090
    live_port: int | None = None
    run_info: str = ""
    duration: float | None = None
    status: str | None = None

    def __post_init__(self) -> None:
        check_status_path(self.status)
        if self.mode not in MODES:
            raise ConfigError(f"--viewer: expected one of {', '.join(MODES)}, got {self.mode!r}")
        if self.duration is not None and not self.duration > 0:
            raise ConfigError(f"--duration: must be > 0, got {self.duration}")
        if not self.recording_id:
            raise ConfigError("--recording-id: must not be empty")
        ports = [("--grpc-port", self.grpc_port), ("--web-port", self.web_port)]
        if self.live_port is not None:
            ports.append(("--live-port", self.live_port))
            if self.live_port in (self.grpc_port, self.web_port):
                raise ConfigError(f"--live-port: {self.live_port} is the gRPC or the web port")
        for name, port in ports:
            if not 0 < int(port) < 65536:
                raise ConfigError(f"{name}: {port} out of range 1..65535")
        try:
            socket.inet_pton(socket.AF_INET6 if ":" in self.host else socket.AF_INET, self.host)
        except OSError:
            raise ConfigError(f"--host: {self.host!r} is not an IP address") from None

    @property
    def grpc_url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"rerun+http://{h}:{self.grpc_port}/proxy"

    @property
    def live_url(self) -> str | None:
        if self.live_port is None:
            return None
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"rerun+http://{h}:{self.live_port}/proxy"

    @property
    def shown_url(self) -> str:
        """What the viewer shows: the live stream where there is one."""
        return self.live_url or self.grpc_url

    @property
    def web_url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.web_port}/?url={urllib.parse.quote(self.shown_url, safe='')}"


def rerun_binary() -> str:
    """The ``rerun`` executable shipped with rerun-sdk (not the Python wrapper,
    which would leave the real binary behind when it is killed)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise ConfigError("rerun: the rerun binary is not installed (pip install rerun-sdk)")
    return found


def rerun_env(exe: str, config_dir: Path) -> dict[str, str]:
    """The environment of the rerun servers: analytics off (nothing leaves the host).

    The rerun binary reads its analytics opt-out from
    ``$XDG_CONFIG_HOME/rerun/analytics.json``; the run gets its own, written
    by ``rerun analytics disable``, so the user's own configuration is left
    as it is.
    """
    env = dict(os.environ, XDG_CONFIG_HOME=str(config_dir))
    if not (config_dir / "rerun" / "analytics.json").exists():
        config_dir.mkdir(parents=True, exist_ok=True)
        subprocess.run([exe, "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30,
                       check=False)
    return env


def _guarded(cmd: list[str]) -> list[str]:
    """``cmd`` with a parent-death signal (``setpriv --pdeathsig``, Linux): a
    server never outlives this process, even when it is killed outright."""
    setpriv = shutil.which("setpriv")
    if sys.platform.startswith("linux") and setpriv:
        return [setpriv, "--pdeathsig", "TERM", "--", *cmd]
    return cmd


def _spawn(cmd: list[str], env: dict[str, str]) -> subprocess.Popen:
    # Its own process group: a signal to ours (Ctrl-C, run_cluster.sh's stop)
    # reaches this process only, which then stops the servers in order, so the
    # recording is closed properly.
    return subprocess.Popen(_guarded(cmd), stdin=subprocess.DEVNULL, env=env, process_group=0)


def has_display() -> bool:
    return sys.platform == "darwin" or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def port_open(host: str, port: int, timeout: float = 0.2) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _wait_port(host: str, port: int, proc: subprocess.Popen, what: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise ConfigError(f"{what}: exited with code {proc.returncode} before listening "
                              f"on {host}:{port} (port taken?)")
        if port_open(host, port):
            return
        time.sleep(0.05)
    raise ConfigError(f"{what}: not listening on {host}:{port} after {timeout:.0f} s")


def _stop(proc: subprocess.Popen | None, sig: int = signal.SIGINT, timeout: float = 5.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    try:
        proc.send_signal(sig)
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    except ProcessLookupError:
        pass


def main(
    scenario_path: str | Path,
    config: ViewerConfig,
    stop: threading.Event | None = None,
    log: NodeLog | None = None,
) -> int:
    """Run the sink until SIGINT/SIGTERM (or ``stop``), or until a server dies.

    ``log``: its log lines (default: ``viewer``'s on stdout and stderr, :mod:`mascore.logfmt`).
    Returns 0 after a clean stop, 1 when a server process died under it.
    """
    from scenario import load_scenario

    scenario = load_scenario(scenario_path)
    node = open_status(config.status, "viewer")
    try:
        return _serve(scenario, config, stop, log or NodeLog("viewer"), node)
    finally:
        node.close()


def _open_stream(config: ViewerConfig, url: str, bp, styles):
    """The sink's stream to the server at ``url``: the blueprint (active and default), the
    run's info and the legends' names and colours, flushed."""
    rec = rerun_api.recording(config.recording_id, url=url, application_id=APPLICATION_ID,
                              default_blueprint=bp)
    rec.send_blueprint(bp, make_active=True, make_default=True)
    if config.run_info:
        rerun_api.log_markdown(rec, "run/info", config.run_info)
    for path, name, rgb in styles:
        rerun_api.style_series(rec, path, name, rgb)
    rec.flush()
    return rec


def _serve(scenario: "Scenario", config: ViewerConfig, stop: threading.Event | None,
           log: NodeLog, node: NodeStatus) -> int:
    """:func:`main` once the scenario is loaded: ``node`` is the sink's status file."""
    node.phase("config")
    warn_if_untested({"rerun-sdk"}, warn=log.warn)
    bp = blueprint(scenario, config.duration)
    # Signals set a StopRequest, never an Event (Event.set deadlocks in a handler
    # that interrupts Event.wait: see mascore.stop); ``stop`` is polled beside it.
    own = StopRequest(slice_s=0.1)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, own.handler)

    save = Path(config.save)
    save.parent.mkdir(parents=True, exist_ok=True)
    exe = rerun_binary()
    env = rerun_env(exe, save.parent / ".rerun-config")
    if port_open(config.host, config.grpc_port):
        raise ConfigError(f"--grpc-port: {config.host}:{config.grpc_port} is already in use")
    if config.live_port is not None and port_open(config.host, config.live_port):
        raise ConfigError(f"--live-port: {config.host}:{config.live_port} is already in use")
    if config.mode == "web" and port_open(config.host, config.web_port):
        raise ConfigError(f"--web-port: {config.host}:{config.web_port} is already in use")

    procs: list[tuple[str, subprocess.Popen]] = []
    live_recs: list = []
    rec = None
    code = 0
    try:
        server = _spawn(
            [exe, "--serve-grpc", "--bind", config.host, "--port", str(config.grpc_port),
             "--save", str(save)], env)
        procs.append(("rerun gRPC server", server))
        _wait_port(config.host, config.grpc_port, server, "rerun gRPC server", 20.0)
        log(f"gRPC {config.grpc_url} recording to {save}")

        rec = _open_stream(config, config.grpc_url, bp, series_styles(scenario))

        if config.live_url is not None:
            # The live view: its own server (nothing saved: the recording has every series
            # at full rate), the light blueprint, the same run info and legends.
            live = _spawn([exe, "--serve-grpc", "--bind", config.host, "--port",
                           str(config.live_port)], env)
            procs.append(("rerun live server", live))
            _wait_port(config.host, config.live_port, live, "rerun live server", 20.0)
            live_recs.append(_open_stream(config, config.live_url,
                                          live_blueprint(scenario, config.duration),
                                          live_styles(scenario)))
            log(f"live view {config.live_url} (the viewer shows it)")

        if config.mode == "web":
            web = _spawn(
                [exe, "--serve-web", "--bind", config.host,
                 "--web-viewer-port", str(config.web_port), config.shown_url], env)
            procs.append(("rerun web viewer", web))
            _wait_port(config.host, config.web_port, web, "rerun web viewer", 20.0)
            log(f"web viewer at {config.web_url}")
        elif config.mode == "native":
            if has_display():
                native = _spawn([exe, "--bind", config.host, "--connect", config.shown_url],
                                env)
                procs.append(("rerun native viewer", native))
                log("native viewer started")
            else:
                log("no display (DISPLAY/WAYLAND_DISPLAY unset): recording only; "
                    f"open it later with `rerun {save}`")
        node.phase("ready")
        log("ready")

        beat = node.beat
        while not (own.wait(0.1) or (stop is not None and stop.is_set())):
            beat()
            for name, p in procs:
                if p.poll() is not None:
                    if name == "rerun native viewer":  # the user closed the window
                        procs.remove((name, p))
                        log("native viewer closed; still recording")
                        break
                    log.error(f"{name} exited with code {p.returncode}")
                    code = 1
                    own.set()
                    break
    finally:
        for r in (rec, *live_recs):
            if r is None:
                continue
            try:
                r.flush(timeout_sec=5.0)     # bounded: the servers may be gone
                r.disconnect()
            except Exception:  # the server may already be gone
                pass
        for _, p in reversed(procs):
            _stop(p)
    log(f"stopped; recording in {save}")
    if code == 0:
        node.phase("done")
    return code
