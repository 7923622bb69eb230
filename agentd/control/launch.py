"""``agentd launch`` (``deploy/run_cluster.sh``): one command to a live run.

Router, netem, leader, followers, monitor and the Rerun sink, started from a
declared plan (:func:`build_plan`, printed by ``--plan``), supervised by
:class:`agentd.control.supervisor.Supervisor`, then the monitor's summary, the
offline prediction of the same run (with every fault the supervisor saw) and
the verdict.

Exit codes: 0 the run matches its prediction (or was not compared); 1 a
start-up or process failure; 2 bad options or input (one line); 3 the run does
not match although the host kept up; 4 it does not and the host did not keep
up (the line names the time scale that would hold); 130 interrupted.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from agentd.control.plan import ProcessSpec, RestartPolicy, RunPlan, ScheduledFault
from agentd.control.supervisor import FileStatus, PosixSpawner, RunFailed, Supervisor, \
    SystemClock
from mascore.errors import ConfigError
from mascore.logfmt import read_log
from scenario.faults import kind_of

__all__ = ["LaunchOptions", "options", "build_plan", "main"]

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENARIO = ROOT / "deploy" / "scenarios" / "paper_a.toml"
RUN_FILES = ("summary.json", "recording.rrd", "events.jsonl", "pids", "run.env",
             "comparison.txt", "simulation", "stats")
REPLACED = ("summary.json", "summary.json.tmp", "recording.rrd", "events.jsonl", "pids",
            "run.env", "run.md", "comparison.txt", "comparison.json", "faults.json", "epoch",
            "gains.json", "simulation", "stats", "checkpoints", "logs", "tls", "status",
            "plan.json", "scenario.toml", "figures")
_RUN_ID = re.compile(r"[A-Za-z0-9_-]+")


def prog() -> str:
    return os.environ.get("MAS_LAUNCH_PROG", "agentd launch")


def note(msg: str) -> None:
    print(f"{prog()}: {msg}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class LaunchOptions:
    """The options of ``agentd launch`` (``deploy/run_cluster.sh --help``)."""

    scenario: str = str(DEFAULT_SCENARIO)
    time_scale: str = "1"
    duration: float | None = None
    viewer: str | None = None
    run_dir: str | None = None
    overwrite: bool = False
    gains: str | None = None
    listen: str = "127.0.0.1"
    router_port: int = 7447
    grpc_port: int = 9876
    web_port: int = 9090
    live_port: int | None = None
    connect: str | None = None
    roles: str = "all"
    run_id: str | None = None
    epoch_ns: int | None = None
    rerun_url: str | None = None
    start_delay: float | None = None
    compare: bool = True
    tolerance: float = 0.05
    keep_viewer: bool = False
    netns_plan: str | None = None
    rt_priority: int = 0
    tls_dir: str | None = None
    insecure: bool = False
    restart: str | None = None
    restart_limit: int | None = None
    watchdog: float | None = None
    plan: bool = False
    mesh: tuple[str, ...] = ()
    netem_shard: str | None = None

    def check(self) -> "LaunchOptions":
        """The options, checked and made absolute; ConfigError (one line) otherwise."""
        ts = self.time_scale
        if ts != "auto":
            _numeric("time_scale", ts)
        for name in _NUMERIC:
            v = getattr(self, name)
            if v is not None and name != "time_scale":
                _numeric(name, v)
        try:
            socket.inet_pton(socket.AF_INET6 if ":" in self.listen else socket.AF_INET, self.listen)
        except OSError:
            raise ConfigError(f"--listen: expected an IP address, got '{self.listen}'") from None
        scn = Path(self.scenario)
        if not scn.is_file():
            raise ConfigError(f"{self.scenario}: no such scenario file")
        viewer = self.viewer
        if viewer is None:
            display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            viewer = "native" if display or sys.platform == "darwin" else "none"
        if viewer not in ("native", "web", "none"):
            raise ConfigError(f"--viewer: expected native, web or none, got '{viewer}'")
        if self.netns_plan is not None and not Path(self.netns_plan).is_file():
            raise ConfigError(f"--netns-plan: {self.netns_plan}: no such file")
        if self.run_id is not None and not _RUN_ID.fullmatch(self.run_id):
            raise ConfigError("--run-id: letters, digits, _ and - only (a Zenoh key chunk), "
                              f"got '{self.run_id}'")
        run_id, tls_dir = self.run_id, self.tls_dir
        if self.insecure and tls_dir is not None:
            raise ConfigError("--tls-dir: not with --insecure")
        if tls_dir is not None:
            d = Path(tls_dir)
            if not d.is_dir():
                raise ConfigError(f"--tls-dir: {tls_dir}: no such directory (make it with "
                                  "agentd certs)")
            d = d.resolve()
            if not (d / "run_id").is_file():
                raise ConfigError(f"--tls-dir: {d}/run_id: no such file (make the directory "
                                  "with agentd certs)")
            tls_run = (d / "run_id").read_text().splitlines()[0].strip()
            if run_id is not None and run_id != tls_run:
                raise ConfigError(f"--run-id: {run_id}, but the certificates of --tls-dir are "
                                  f"for run {tls_run}")
            run_id, tls_dir = tls_run, str(d)
        if self.rerun_url is not None and not re.fullmatch(r"rerun\+https?://.+/proxy",
                                                           self.rerun_url):
            raise ConfigError("--rerun-url: expected rerun+http://HOST:PORT/proxy, got "
                              f"'{self.rerun_url}'")
        gains = self.gains
        if gains is not None:
            if not Path(gains).is_file():
                raise ConfigError(f"--gains: {gains}: no such file (compute it with: design "
                                  f"gains SCENARIO -o {gains})")
            gains = str(Path(gains).resolve())
        from agentd.router import parse_endpoint
        from netem.config import parse_shard

        for ep in self.mesh:
            try:
                parse_endpoint(ep)
            except ConfigError as exc:
                raise ConfigError(f"--mesh: {exc}") from None
        if self.netem_shard is not None:
            try:
                parse_shard(self.netem_shard)
            except ConfigError as exc:
                raise ConfigError(f"--netem-shard: {str(exc).removeprefix('--shard: ')}") from None
        if (self.mesh or self.netem_shard) and self.netns_plan is not None:
            raise ConfigError(f"--{'mesh' if self.mesh else 'netem-shard'}: not with "
                              "--netns-plan (a routed namespace plan has them: "
                              "deploy/netns/up.sh ... HOSTS)")
        if self.restart not in (None, "never", "on-failure", "always"):
            raise ConfigError(f"--restart: expected never, on-failure or always, got "
                              f"'{self.restart}'")
        return replace(self, scenario=str(scn.resolve()), viewer=viewer, run_id=run_id,
                       tls_dir=tls_dir, gains=gains)


_NUMBER = re.compile(r"[0-9.eE+-]+")

#: The numeric options: (type, rule, what a good value is).
_NUMERIC = {
    "time_scale": (float, lambda v: v >= 1, "a number >= 1 or auto"),
    "duration": (float, lambda v: v > 0, "a positive number of scenario seconds"),
    "tolerance": (float, lambda v: v >= 0, "a number >= 0"),
    "start_delay": (float, lambda v: v >= 0.5, "a number >= 0.5"),
    "rt_priority": (int, lambda v: 0 <= v <= 99, "0 (off) .. 99"),
    "router_port": (int, lambda v: 1 <= v <= 65535, "a port 1..65535"),
    "grpc_port": (int, lambda v: 1 <= v <= 65535, "a port 1..65535"),
    "web_port": (int, lambda v: 1 <= v <= 65535, "a port 1..65535"),
    "live_port": (int, lambda v: 1 <= v <= 65535, "a port 1..65535"),
    "epoch_ns": (int, lambda v: 10 ** 15 <= v < 10 ** 20,
                 "wall-clock nanoseconds (date +%s%N)"),
    "restart_limit": (int, lambda v: v >= 0, "a number of restarts >= 0"),
    "watchdog": (float, lambda v: v >= 0, "wall seconds >= 0 (0: off)"),
}


def _numeric(name: str, raw) -> float | int:
    """The option ``name``'s value from its text (or number); one-line ConfigError."""
    kind, rule, what = _NUMERIC[name]
    text = str(raw).strip()
    try:
        if not _NUMBER.fullmatch(text):
            raise ValueError
        v = kind(text) if kind is float else int(text, 10)
        if kind is float and not math.isfinite(v):
            raise ValueError
        ok = rule(v)
    except ValueError:
        ok = False
    if not ok:
        raise ConfigError(f"--{name.replace('_', '-')}: expected {what}, got '{raw}'")
    return v


def options(**raw) -> LaunchOptions:
    """:class:`LaunchOptions` from the command line's text values (checked, one line each)."""
    for name in _NUMERIC:
        if name == "time_scale" or raw.get(name) is None:
            continue
        raw[name] = _numeric(name, raw[name])
    return LaunchOptions(**raw)


# --------------------------------------------------------------------------- the plan


def _bracket(addr: str) -> str:
    return f"[{addr}]" if ":" in addr else addr


def _roles(spec: str, ids: tuple[int, ...], name: str) -> list[str]:
    want: list[str] = []

    def add(r):
        if r not in want:
            want.append(r)

    for r in spec.split(","):
        if r == "all":
            for x in ("router", "viewer", "netem", "monitor", "agent0"):
                add(x)
            for i in ids:
                add(f"agent{i}")
        elif r in ("router", "viewer", "netem", "monitor"):
            add(r)
        elif r == "agents":
            add("agent0")
            for i in ids:
                add(f"agent{i}")
        elif re.fullmatch(r"[0-9]+", r) and (int(r) == 0 or int(r) in ids):
            add(f"agent{int(r)}")
        else:
            raise ConfigError(f"--roles: '{r}' is not router, viewer, netem, monitor, agents or "
                              f"an agent id of {name} (0 {' '.join(map(str, ids))})")
    return want


def _netns(path: str, roles: list[str]) -> tuple[dict, dict]:
    ns, addr = {}, {}
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 3:
            raise ConfigError(f"--netns-plan: {path}: expected 'role namespace address', got "
                              f"{line.strip()[:80]!r}")
        ns[parts[0]], addr[parts[0]] = parts[1], parts[2]
    for r in roles:
        if r not in ns:
            raise ConfigError(f"--netns-plan: no line for '{r}' in {path}")
    return ns, addr


def host_role(kind: str, k: int) -> str:
    """The role of host ``k``'s router or netem shard in a routed layout: ``router``,
    ``router1``, ... (host 0 keeps the plain names)."""
    return kind if k == 0 else f"{kind}{k}"


def _hosts(ns: dict, ids: tuple[int, ...], path: str) -> int:
    """The number of hosts H of a namespace plan: one router per host (``router``,
    ``router1``, ...); with H > 1 host k also runs netem shard k/H, which serves the links
    into agents ``i % H == k``, so those agents must be in host k's namespace."""
    h = 1
    while host_role("router", h) in ns:
        h += 1
    if h == 1:
        return 1
    for k in range(h):
        net = host_role("netem", k)
        if ns.get(net) != ns[host_role("router", k)]:
            raise ConfigError(f"--netns-plan: {path}: host {k} needs netem shard '{net}' "
                              f"in its router's namespace {ns[host_role('router', k)]}")
    for i in (0, *ids):
        want = ns[host_role("router", i % h)]
        if ns[f"agent{i}"] != want:
            raise ConfigError(f"--netns-plan: {path}: agent{i} is in {ns[f'agent{i}']}, but "
                              f"netem shard {i % h}/{h} serves its links in {want} (agent i "
                              f"on host i % {h})")
    return h


@dataclass(frozen=True)
class _Ctx:
    """What the plan is built from, besides the scenario."""

    opts: LaunchOptions
    run_dir: Path
    run_id: str
    time_scale: float
    duration: float
    gains: str
    tls_dir: str | None
    bin: Path


def build_plan(scn, c: _Ctx) -> RunPlan:
    """The run plan of this machine: every process it starts, and how.

    Pure: reads nothing and starts nothing (the network-namespace plan is read
    by the caller into ``opts``' namespaces)."""
    o = c.opts
    ids = tuple(scn.ids)
    want = _roles(o.roles, ids, scn.name)
    if o.connect:
        want = [r for r in want if r != "router"]
    if o.rerun_url:
        want = [r for r in want if r != "viewer"]
    if not want:
        raise ConfigError("--roles: nothing to start")
    if o.mesh and "router" not in want:
        raise ConfigError("--mesh: this machine starts no router (--roles or --connect)")
    if o.netem_shard and "netem" not in want:
        raise ConfigError("--netem-shard: this machine starts no netem (--roles)")
    ns, addr = ({}, {})
    n_hosts = 1
    if o.netns_plan:
        ns, addr = _netns(o.netns_plan, ["router", "viewer", "netem", "monitor", "agent0",
                                         *(f"agent{i}" for i in ids)])
        n_hosts = _hosts(ns, ids, o.netns_plan)
    router_addr = addr.get("router", o.listen)
    viewer_addr = addr.get("viewer", o.listen)
    secure = not o.insecure
    proto = "tls" if secure else "tcp"
    router_ep = f"{proto}/{_bracket(router_addr)}:{o.router_port}"
    connect_ep = o.connect or router_ep
    # a routed layout (docs/deploy.md): host k's router at its own address, meshed with the
    # routers before it; every process connects to the router of its own namespace
    host_eps = [f"{proto}/{_bracket(addr[host_role('router', k)])}:{o.router_port}"
                for k in range(n_hosts)] if n_hosts > 1 else [router_ep]
    host_of_ns = {ns[host_role("router", k)]: k for k in range(n_hosts)} if n_hosts > 1 else {}

    def connect_of(role: str) -> str:
        k = host_of_ns.get(ns.get(role))
        return connect_ep if k is None else host_eps[k]
    rerun_url = o.rerun_url or f"rerun+http://{_bracket(viewer_addr)}:{o.grpc_port}/proxy"
    # The live view's server (agentd.liveview): where the sink and the monitor run together,
    # a free port unless --live-port names one; a split run names it on every machine.
    live_port = o.live_port
    if live_port is None and "viewer" in want and "monitor" in want:
        live_port = _free_port_near(viewer_addr)
    live_url = (f"rerun+http://{_bracket(viewer_addr)}:{live_port}/proxy"
                if live_port is not None and not o.rerun_url else None)
    rd = c.run_dir
    status = rd / "status"
    sv = scn.runtime.supervision
    watchdog = sv.watchdog if o.watchdog is None else o.watchdog

    def policy(role_pol: str) -> RestartPolicy:
        return RestartPolicy(o.restart or role_pol, sv.limit if o.restart_limit is None
                             else o.restart_limit, sv.backoff, sv.backoff_max, sv.window)

    rt = ["--rt-priority", str(o.rt_priority)] if o.rt_priority else []
    tls = ["--tls-dir", c.tls_dir] if secure else []
    router_tls = ([*tls, "--access-control", f"{c.tls_dir}/access_control.json"]
                  if secure else [])
    scale = f"{c.time_scale:g}"
    dur = f"{c.duration:g}"

    def base(role: str) -> list[str]:
        return ["--time-scale", scale, "--connect", connect_of(role), *tls]
    rerun = ["--rerun-url", rerun_url, "--recording-id", c.run_id]
    netem_router = ("router" in want and "netem" in want and not o.netns_plan
                    and not o.netem_shard and not o.mesh
                    and os.environ.get("MAS_SEPARATE_ROUTER", "0") != "1")
    barrier_roles = [r for r in ["monitor", "agent0", *(f"agent{i}" for i in ids)] if r in want]
    barrier = o.start_delay is None and o.epoch_ns is None and bool(barrier_roles)
    epoch_file = str(rd / "epoch")
    epoch_arg = ["--epoch-file", epoch_file] if barrier else ["--epoch-ns", "{epoch_ns}"]
    later = "barrier" if barrier else "together"
    b = c.bin
    procs: list[ProcessSpec] = []

    def add(role, argv, stage, **kw):
        kw.setdefault("watchdog", watchdog)
        kw.setdefault("startup_timeout", sv.startup_timeout)
        procs.append(ProcessSpec(role, tuple(str(a) for a in argv), stage,
                                 netns=ns.get(role), **kw))

    def st(role):
        return ["--status", str(status / f"{role}.json")]

    if netem_router:
        add("netem", [b / "netem", "run", o.scenario, "--run-id", c.run_id, "--listen", router_ep,
                      "--epoch-file", epoch_file, "--time-scale", scale,
                      *(["--tls-dir", c.tls_dir, "--identity", "router", "--access-control",
                         f"{c.tls_dir}/access_control.json"] if secure else []),
                      *rerun, "--app-id", "mas", *rt, *st("netem")],
            "router", ready="listening", ready_timeout=60.0, restart=policy(sv.netem),
            hosts=("netem", "router"))
    elif "router" in want:
        for k in range(n_hosts):
            r = host_role("router", k)
            mesh = [a for ep in (*host_eps[:k], *o.mesh) for a in ("--connect", ep)]
            add(r, [b / "agentd", "router", "--listen", host_eps[k], *mesh, *router_tls,
                    *st(r)], "router", ready="listening", ready_timeout=20.0,
                restart=policy(sv.router), stop_group=2, serving="listening")
    if "viewer" in want:
        add("viewer", [b / "agentd", "viewer", o.scenario, "--viewer", o.viewer, "--recording-id",
                       c.run_id, "--save", rd / "recording.rrd", "--host", viewer_addr,
                       "--grpc-port", o.grpc_port, "--web-port", o.web_port,
                       *(["--live-port", live_port] if live_url else []), "--run-info",
                       rd / "run.md", "--duration", dur, *st("viewer")],
            "sink", ready="ready", ready_timeout=40.0, restart=RestartPolicy("never"),
            serving="ready",
            stop_group=1, stop_ladder=(("TERM", 10.0), ("KILL", 2.0)))
    sink_dep = ("viewer",) if "viewer" in want else ()
    router_dep = (("netem",) if netem_router else ("router",) if "router" in want else ())

    def router_of(role: str) -> tuple[str, ...]:
        k = host_of_ns.get(ns.get(role))
        return router_dep if k is None or "router" not in want else (host_role("router", k),)
    if "monitor" in want:
        add("monitor", [b / "agentd", "monitor", o.scenario, "--run-id", c.run_id, *epoch_arg,
                        *base("monitor"), "--summary", rd / "summary.json", "--duration", dur, *rerun,
                        *(["--rerun-live-url", live_url] if live_url else []),
                        "--events", rd / "events.jsonl", "--faults-executed",
                        rd / "faults.json", *st("monitor")],
            later, ready="ready" if barrier else None, ready_timeout=300.0,
            restart=policy(sv.monitor), exit_ok="any",
            depends_on=router_of("monitor") + sink_dep)
    for i in (0, *ids):
        role = f"agent{i}"
        if role not in want:
            continue
        add(role, [b / "agentd", "run", o.scenario, "--agent", i,
                   *([] if i == 0 else ["--gains", c.gains]), "--run-id", c.run_id,
                   *epoch_arg, *base(role), "--duration", dur, "--stats",
                   rd / "stats" / f"{role}.json", "--checkpoint-dir", rd / "checkpoints", *rt,
                   *st(role)],
            later, ready="ready" if barrier else None, ready_timeout=300.0,
            restart=policy(sv.agents), exit_ok="end", depends_on=router_of(role))
    if "netem" in want and not netem_router:
        for k in range(n_hosts):
            r = host_role("netem", k)
            shard = (["--shard", f"{k}/{n_hosts}"] if n_hosts > 1 else
                     ["--shard", o.netem_shard] if o.netem_shard else [])
            add(r, [b / "netem", "run", o.scenario, "--run-id", c.run_id, "--epoch-ns",
                    "{epoch_ns}", *shard, *base(r), *rerun, "--app-id", "mas", *rt, *st(r)],
                "epoch" if barrier else "together", ready="config" if barrier else None,
                ready_timeout=60.0, restart=policy(sv.netem), depends_on=router_of(r))
    kills = []
    for f in scn.faults:
        kind = kind_of(f)
        if kind.applies != "supervisor":
            continue
        role = f.target
        if (n_hosts > 1 or o.mesh or o.netem_shard) and f.target in ("router", "netem"):
            # one router and one netem shard per host: a kill takes down one host's share,
            # which the prediction (one router, one netem) does not model
            raise ConfigError(f"faults[{f.index}]: a kill of {f.target} in a routed layout "
                              "(one per host) is not predicted by the simulation; kill an "
                              "agent, or run the single-router layout")
        if netem_router and f.target in ("router", "netem"):
            role = "netem"
        kills.append(ScheduledFault(f.index, kind.name, f.target, float(f.start), role))
    return RunPlan(
        run_id=c.run_id, scenario=o.scenario, run_dir=str(rd), time_scale=c.time_scale,
        duration=c.duration, processes=tuple(procs), faults=tuple(kills),
        ports={"router": o.router_port, "grpc": o.grpc_port, "web": o.web_port,
               **({"live": live_port} if live_url else {})},
        paths={"connect": connect_ep, "router_endpoint": router_ep, "rerun_url": rerun_url,
               "tls_dir": c.tls_dir, "gains": c.gains, "epoch_file": epoch_file,
               "status": str(status), "router_address": router_addr,
               "router_addresses": " ".join(addr[host_role("router", k)]
                                            for k in range(n_hosts)) if n_hosts > 1
               else router_addr,
               "viewer_address": viewer_addr},
        epoch="barrier" if barrier else "given" if o.epoch_ns is not None else "delay")


# --------------------------------------------------------------------------- helpers


def _port_in_use(host: str, port: int, timeout: float = 0.5) -> bool:
    from agentd.viewer import port_open

    return port_open(host, port, timeout=timeout)


def _free_port_near(host: str) -> int:
    """A free port on ``host`` (on loopback when ``host`` is not an address of this
    machine, e.g. a namespace's)."""
    try:
        return _free_port(host)
    except OSError:
        return _free_port("127.0.0.1")


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


class _Events:
    """RUN_DIR/events.jsonl, one JSON object per line (agentd.events reads it)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.write_text("")

    def __call__(self, event, role, t, wall_ns, **fields) -> None:
        rec = {"t": t, "wall_ns": wall_ns, "event": event, "role": role, **fields}
        with self.path.open("a") as f:
            f.write(json.dumps(rec) + "\n")


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _summary_table(summary_path: Path) -> str:
    s = json.loads(summary_path.read_text())

    def f(v):
        return "      n/a" if v is None else f"{v:9.3g}"

    agents = sorted(s.get("agents", {}).items(), key=lambda kv: int(kv[0]))
    phases = s.get("phases", [])
    heads = [f"  rms|y-y0|[{a:g},{b:g})" for a, b in phases]
    lines = ["agent  final|y-y0|  final|xi-x0|" + "".join(heads)]
    for i, a in agents:
        lines.append(f"{i:>5}  {f(a.get('final_tracking'))}    {f(a.get('final_observer'))}  "
                     + "".join(f"  {f(p.get('rms_tracking')):>{len(h) - 2}}"
                               for p, h in zip(a.get("phases", []), heads)))
    lines.append(f"scenario time covered: {s.get('duration', 0):g} s of "
                 f"{s.get('planned_duration', 0):g} s")
    return "\n".join(lines)


# --------------------------------------------------------------------------- main


class _Interrupted(Exception):
    pass


def main(opts: LaunchOptions, out=sys.stdout) -> int:
    """Run ``opts``; returns the exit code (see the module docstring)."""
    try:
        return _Launch(opts, out).run()
    except ConfigError as exc:
        note(str(exc))
        return 2


class _Launch:
    def __init__(self, opts: LaunchOptions, out) -> None:
        self.opts = opts.check()
        self.out = out
        self.sup: Supervisor | None = None
        self.finished: int | None = None

    def say(self, line: str = "") -> None:
        print(line, file=self.out, flush=True)

    # -- set-up ---------------------------------------------------------------

    def run(self) -> int:
        o = self.opts
        from scenario import load_scenario

        try:
            scn = load_scenario(o.scenario)
        except ConfigError as exc:
            raise ConfigError(f"{o.scenario}: {exc}") from None
        self.scn = scn
        duration = o.duration if o.duration is not None else scn.runtime.duration
        stem = Path(o.scenario).stem
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        run_dir = Path(o.run_dir) if o.run_dir else ROOT / "runs" / stamp
        if not o.run_dir and run_dir.exists():
            run_dir = Path(f"{run_dir}-{os.getpid()}")
        run_id = o.run_id or os.environ.get("MAS_RUN_ID") or \
            f"r{re.sub(r'[^0-9]', '', stamp)}{os.getpid()}"
        bin_dir = Path(sys.executable).parent
        want = _roles(o.roles, tuple(scn.ids), scn.name)
        if o.connect:
            want = [r for r in want if r != "router"]
        if o.time_scale == "auto" and ("router" not in want or o.netns_plan):
            raise ConfigError("--time-scale auto: needs this machine to start the run's router "
                              "(not with --connect, --roles without router or --netns-plan); "
                              "give a number")
        if not o.insecure and o.tls_dir is None and "router" not in want:
            raise ConfigError("--tls-dir: this machine starts no router (--roles or --connect): "
                              "give the run's certificates, made once with agentd certs and "
                              "copied (docs/security.md), or --insecure")
        gains = o.gains or str(ROOT / "runs" / "gains" / f"{stem}.json")
        tls_dir = None if o.insecure else o.tls_dir or str(run_dir.resolve() / "tls")
        ctx = _Ctx(o, run_dir.resolve(), run_id, 1.0 if o.time_scale == "auto"
                   else float(o.time_scale), float(duration), gains, tls_dir, bin_dir)
        plan = build_plan(scn, ctx)
        if o.plan:
            self.say(plan.to_json())
            return 0

        # a finished (or running) run is never written over without --overwrite
        held = [f for f in RUN_FILES if (run_dir / f).exists()]
        if held:
            if not o.overwrite:
                raise ConfigError(f"--run-dir: {run_dir} already holds a run ({' '.join(held)}); "
                                  "pick another directory or pass --overwrite to replace it")
            for f in REPLACED:
                p = run_dir / f
                if p.resolve() == Path(o.scenario):
                    continue                     # re-running the run directory's own scenario
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                elif p.exists() or p.is_symlink():
                    p.unlink()
        try:
            (run_dir / "logs").mkdir(parents=True, exist_ok=True)
        except OSError:
            raise ConfigError(f"--run-dir: cannot create {run_dir}") from None
        run_dir = run_dir.resolve()
        self.run_dir = run_dir
        logs = run_dir / "logs"
        pp = plan.paths
        if not o.netns_plan:
            ra, va = pp["router_address"], pp["viewer_address"]
            if "router" in want and _port_in_use(ra, o.router_port):
                raise ConfigError(f"--router-port: {ra}:{o.router_port} is already in use "
                                  "(another run? pick another port)")
            if "viewer" in plan.roles and _port_in_use(va, o.grpc_port):
                raise ConfigError(f"--grpc-port: {va}:{o.grpc_port} is already in use (pick "
                                  "another port)")
            if "viewer" in plan.roles and o.viewer == "web" and _port_in_use(va, o.web_port):
                raise ConfigError(f"--web-port: {va}:{o.web_port} is already in use (pick "
                                  "another port)")

        # security: the run's CA and certificates (or those of --tls-dir)
        if not o.insecure:
            if o.tls_dir is None:
                hosts = []
                for h in (*pp["router_addresses"].split(), "127.0.0.1", "::1", "localhost"):
                    if h not in hosts:
                        hosts.append(h)
                cmd = [str(bin_dir / "agentd"), "certs", o.scenario, "--run-id", run_id,
                       "--tls-dir", tls_dir, *[a for h in hosts for a in ("--router-host", h)]]
                if self._logged(cmd, logs / "certs.log") != 0:
                    print((logs / "certs.log").read_text(errors="replace"), file=sys.stderr,
                          end="")
                    raise ConfigError(f"agentd certs failed (log: {logs}/certs.log)")
            security = ("TLS with mutual authentication, router access control (certificates: "
                        f"{tls_dir})")
        else:
            security = "INSECURE: plain TCP, no authentication, no access control"
            note(f"--insecure: plain TCP without authentication; any process that reaches "
                 f"{pp['router_endpoint']} can publish as any agent and change links "
                 "(docs/security.md)")

        self._gains(scn, gains, stem, any(r.startswith("agent") and r != "agent0" for r in want),
                    logs)
        if Path(gains).is_file():
            shutil.copyfile(gains, run_dir / "gains.json")

        if o.time_scale == "auto":
            scale = self._probe(tls_dir, run_id, pp["router_address"], logs)
            ctx = replace(ctx, time_scale=scale)
            plan = build_plan(scn, ctx)
        self.plan = plan
        _write_atomic(run_dir / "plan.json", plan.to_json() + "\n")
        if (run_dir / "scenario.toml").resolve() != Path(o.scenario):
            shutil.copyfile(o.scenario, run_dir / "scenario.toml")   # the run directory re-runs
        return self._execute(plan, scn, ctx, security)

    def _logged(self, cmd: list[str], log: Path) -> int:
        with log.open("wb") as f:
            return subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL).returncode

    def _gains(self, scn, gains: str, stem: str, followers: bool, logs: Path) -> None:
        if not followers:
            return
        from design.exceptions import GainsError
        from design.gains import load_gains

        def check() -> str | None:
            if not Path(gains).is_file():
                return "missing"
            try:
                load_gains(gains, scn)
            except GainsError as exc:
                return str(exc)
            return None

        bad = check()
        if bad is not None and self.opts.gains is not None:
            # a file the user named is input: refused, never written over
            raise ConfigError(f"--gains: {bad.splitlines()[0][:300]} (recompute it with design "
                              "gains, or leave --gains out for the cache)")
        if bad is None:
            return
        Path(gains).parent.mkdir(parents=True, exist_ok=True)
        if bad == "missing":
            note(f"computing gains for {scn.name} -> {gains} (design gains)")
        else:
            note(f"gains {gains} are stale ({bad[:200]}); recomputing")
        tmp = f"{gains}.{os.getpid()}.tmp"    # moved into place: a concurrent run never reads half
        cmd = [str(Path(sys.executable).parent / "design"), "gains", self.opts.scenario, "-o", tmp]
        if self._logged(cmd, logs / "design.log") != 0:
            Path(tmp).unlink(missing_ok=True)
            print(_tail(logs / "design.log", 20), file=sys.stderr)
            raise ConfigError(f"design gains failed (log: {logs}/design.log)")
        os.replace(tmp, gains)

    def _probe(self, tls_dir, run_id, router_addr, logs: Path) -> float:
        """--time-scale auto: a router configured as the run's on a free port, probed."""
        o = self.opts
        proto = "tcp" if o.insecure else "tls"
        port = _free_port(router_addr)
        ep = f"{proto}/{_bracket(router_addr)}:{port}"
        bin_dir = Path(sys.executable).parent
        tls = [] if o.insecure else ["--tls-dir", tls_dir, "--access-control",
                                     f"{tls_dir}/access_control.json"]
        status = self.run_dir / "status" / "probe-router.json"
        with (logs / "probe-router.log").open("wb") as lf:
            router = subprocess.Popen([str(bin_dir / "agentd"), "router", "--listen", ep, *tls,
                                       "--status", str(status)], stdout=lf,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            from mascore.status import read_status

            end = time.monotonic() + 20
            ok = False
            while time.monotonic() < end and router.poll() is None:
                st = read_status(status)
                if st and st.get("pid") == router.pid and "listening" in st.get("phases", {}):
                    ok = True
                    break
                time.sleep(0.05)
            scale = None
            if ok:
                args = [str(bin_dir / "agentd"), "probe", o.scenario, "--run-id", run_id,
                        "--connect", ep, *([] if o.insecure else ["--tls-dir", tls_dir])]
                with (logs / "probe.log").open("wb") as pf:
                    r = subprocess.run(args, stdout=subprocess.PIPE, stderr=pf,
                                       stdin=subprocess.DEVNULL)
                last = r.stdout.decode().strip().splitlines()[-1:] if r.returncode == 0 else []
                try:
                    scale = float(last[0]) if last else None
                except ValueError:
                    scale = None
        finally:
            router.terminate()
            try:
                router.wait(10)
            except subprocess.TimeoutExpired:
                router.kill()
                router.wait()
        if scale is None:
            for f in ("probe-router.log", "probe.log"):
                print(_tail(logs / f, 40), file=sys.stderr)
            raise ConfigError("--time-scale auto: the transport probe failed (logs: "
                              f"{logs}/probe.log, probe-router.log)")
        for line in (logs / "probe.log").read_text(errors="replace").splitlines():
            if line.startswith("time scale auto: "):
                self.say(line)
        return scale

    # -- execution ------------------------------------------------------------

    def _execute(self, plan: RunPlan, scn, ctx: _Ctx, security: str) -> int:
        o, rd = self.opts, self.run_dir
        logs = rd / "logs"
        for d in ("stats", "checkpoints", "status"):
            (rd / d).mkdir(exist_ok=True)
        (rd / "pids").write_text("")
        events = _Events(rd / "events.jsonl")
        _write_atomic(rd / "faults.json", "[]\n")
        epoch_file = Path(plan.paths["epoch_file"])
        epoch_file.unlink(missing_ok=True)

        def on_spawn(role, pid, argv):
            with (rd / "pids").open("a") as f:
                f.write(f"{role} {pid} {' '.join(argv)}\n")

        def on_faults(rec):
            _write_atomic(rd / "faults.json", json.dumps(rec) + "\n")

        accepts = None
        if not o.netns_plan:       # in namespaces the router's address is not this host's
            host, port = plan.paths["router_address"], o.router_port

            def accepts() -> bool:
                return _port_in_use(host, port, timeout=0.05)

        sup = Supervisor(plan.processes, PosixSpawner(), SystemClock(),
                         FileStatus(plan.paths["status"]),
                         log_path=lambda r: str(logs / f"{r}.log"), emit=events, note=note,
                         on_faults=on_faults, on_spawn=on_spawn, router_accepts=accepts)
        self.sup = sup
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM,
                                                               signal.SIGHUP)}
        try:
            return self._supervise(plan, scn, ctx, security, sup, epoch_file)
        except _Interrupted:
            print(file=sys.stderr)
            if self.finished is not None:
                note("stopping the viewer")
                sup.stop()
                return self.finished
            note("interrupted: stopping every process of the run")
            sup.stop()
            return 130
        except RunFailed as exc:
            if exc.exited:
                log = self.run_dir / "logs" / f"{exc.exited}.log"
                note(f"{exc}; the end of its log ({log}):")
                print(_tail(log), file=sys.stderr)
                note(f"stopping the run because {exc.exited} exited")
            else:
                note(str(exc))
            sup.stop()
            return 1
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            sup.stop()

    def _on_signal(self, signum, frame):
        raise _Interrupted()

    def _fail(self, role: str, what: str):
        log = self.run_dir / "logs" / f"{role}.log"
        print(f"{prog()}: {role}: its log ({log}):\n{_tail(log, 20)}", file=sys.stderr)
        raise RunFailed(what)

    def _ready(self, sup, spec: ProcessSpec, failure: str) -> None:
        if spec.ready is None:
            return
        try:
            sup.wait_ready(spec.role, spec.ready, spec.ready_timeout)
        except RunFailed as exc:
            note(str(exc))
            self._fail(spec.role, failure)

    def _supervise(self, plan: RunPlan, scn, ctx: _Ctx, security: str, sup: Supervisor,
                   epoch_file: Path) -> int:
        o, rd = self.opts, self.run_dir
        by_stage = {s: [p for p in plan.processes if p.stage == s] for s in
                    ("router", "sink", "barrier", "epoch", "together")}
        ids = " ".join(map(str, scn.ids))
        (rd / "run.md").write_text(
            f"# Run {plan.run_id}\n\n| | |\n|---|---|\n| scenario | `{scn.name}` ({o.scenario}) |\n"
            f"| followers | {ids} |\n| time scale | {plan.time_scale:g} |\n"
            f"| duration | {plan.duration:g} s (scenario time) |\n"
            f"| router | {plan.paths['connect']} |\n| security | {security} |\n"
            f"| recording | {rd}/recording.rrd |\n| logs | {rd}/logs |\n")
        for p in by_stage["router"]:
            sup.start(p.role)
            self._ready(sup, p, "netem (the router) did not start (port "
                        f"{o.router_port} taken?)" if p.role == "netem" else
                        f"the Zenoh router did not start (port {o.router_port} taken?)")
        t_sink = time.monotonic()
        for p in by_stage["sink"]:
            sup.start(p.role)
            self._ready(sup, p, "the Rerun sink did not start")
        sink_s = time.monotonic() - t_sink
        has_sink = bool(by_stage["sink"])
        netem_router = any(p.role == "netem" and p.stage == "router" for p in plan.processes)
        if plan.epoch == "barrier":
            # A start barrier: the monitor and the agents get ready (imports, model, Zenoh
            # session, subscriptions) and wait; once all are, netem starts with an epoch a
            # little ahead, and the epoch is written to the file.
            for p in by_stage["barrier"]:
                sup.start(p.role)
            for p in by_stage["barrier"]:
                self._ready(sup, p, f"{p.role} did not get ready")
            netem_s = max(3.0, 2 + 1.5 * sink_s) if has_sink else 5.0
            if netem_router:
                netem_s = 2.0
            netem_s = round(netem_s, 1)
            epoch_ns = time.time_ns() + round(netem_s * 1e9)
            sup.set_epoch(epoch_ns, plan.time_scale, plan.duration)
            for p in by_stage["epoch"]:
                sup.start(p.role)
                self._ready(sup, p, "netem did not start")
            _write_atomic(epoch_file, f"{epoch_ns}\n")
            epoch_note = f"{netem_s:.1f} s after every process was ready"
        else:
            if o.start_delay is not None:
                delay = o.start_delay
            else:
                n_later = len(by_stage["together"])
                cores = os.cpu_count() or 1
                v = sink_s if has_sink else 2.0
                delay = round(min(120.0, max(6.0, 4 + 2 * v * n_later / cores)), 1)
            epoch_ns = o.epoch_ns if o.epoch_ns is not None else time.time_ns() + round(delay * 1e9)
            epoch_note = "given" if o.epoch_ns is not None else f"in {delay:g} s"
            sup.set_epoch(epoch_ns, plan.time_scale, plan.duration)
            if netem_router:
                _write_atomic(epoch_file, f"{epoch_ns}\n")
            for p in by_stage["together"]:
                sup.start(p.role)
        self.epoch_ns = epoch_ns
        (rd / "run.env").write_text(
            f"run_id={plan.run_id}\nrecording_id={plan.run_id}\nepoch_ns={epoch_ns}\n"
            f"time_scale={plan.time_scale:g}\nduration={plan.duration:g}\n"
            f"connect={plan.paths['connect']}\nrerun_url={plan.paths['rerun_url']}\n"
            f"tls_dir={plan.paths['tls_dir'] or ''}\n")
        self._banner(plan, scn, security, epoch_ns, epoch_note)

        # -- supervise: the run is over when the monitor has written its summary (or, on a
        # machine without it, when this machine's agents have finished, or at the run's end)
        sup.schedule(plan.faults)
        end_ns = sup.end_ns
        deadline = end_ns + 60_000_000_000
        roles = plan.roles
        agents = [r for r in roles if r.startswith("agent")]
        finish_ns = None
        wall_s = plan.duration / plan.time_scale
        every = min(10.0, max(5.0, wall_s / 10))      # progress: at least every 10 s of wall
        next_progress = time.monotonic() + every
        while True:
            sup.step()
            if time.monotonic() >= next_progress and time.time_ns() < end_ns:
                self._progress(plan, sup, epoch_ns)
                next_progress += every
            if "monitor" in sup.finished and finish_ns is None:
                finish_ns = time.time_ns()
            pending = any(r not in sup.finished for r in agents)
            now = time.time_ns()
            if "monitor" in roles:
                if finish_ns is not None and (not pending or now >= finish_ns + 5_000_000_000):
                    break
            elif agents:
                if not pending:
                    break
            elif now >= end_ns + 5_000_000_000:
                break
            if now >= deadline:
                raise RunFailed("the run has not finished 60 s after its end")
            time.sleep(sup.nap())
        return self._finish(plan, scn, sup)

    def _progress(self, plan, sup: Supervisor, epoch_ns: int) -> None:
        """One line: scenario time, share done, wall clock left, the monitor's errors."""
        t = max(0.0, (time.time_ns() - epoch_ns) * 1e-9 * plan.time_scale)
        left = max(0.0, (plan.duration - t) / plan.time_scale)
        restarts = sum(p.restarts for p in sup.procs.values())
        # a machine that starts no monitor (--roles) has no monitor's errors to show
        mon = (sup.phase("monitor") or {}).get("progress", "") if "monitor" in sup.procs else ""
        mon = mon.split(": ", 1)[1] if ": " in mon else mon
        line = (f"  t = {t:5.0f} s of {plan.duration:g} ({100 * t / plan.duration:3.0f} %), "
                f"{left:.0f} s left" + (f", {restarts} restarts" if restarts else "")
                + (f"; {mon}" if mon else ""))
        print(line, file=sys.stderr, flush=True)     # progress: stderr, the report stdout

    def _banner(self, plan, scn, security, epoch_ns, epoch_note) -> None:
        o, rd = self.opts, self.run_dir
        bin_dir = Path(sys.executable).parent
        wall = plan.duration / plan.time_scale
        say = self.say
        say(f"run {plan.run_id}: {scn.name}, {plan.duration:g} s at time scale "
            f"{plan.time_scale:g} (~{wall:.1f} s of wall clock)")
        say(f"  processes      {' '.join(plan.roles)}")
        say(f"  run directory  {rd}")
        say(f"  logs           {rd}/logs/<process>.log")
        say(f"  plan           {rd}/plan.json   (every process, its command and policy)")
        if "viewer" in plan.roles:
            say(f"  recording      {rd}/recording.rrd   (open later: {bin_dir}/rerun "
                f"{rd}/recording.rrd)")
            st = self.sup.phase("viewer") or {}
            if o.viewer == "web" and st.get("web_url"):
                say(f"  web viewer     {st['web_url']}")
            elif o.viewer == "web":
                for line in read_log(rd / "logs" / "viewer.log"):
                    if line.name == "viewer" and line.text.startswith("web viewer at "):
                        say("  web viewer     " + line.text.removeprefix("web viewer at "))
            elif o.viewer == "native":
                text = (rd / "logs" / "viewer.log").read_text(errors="replace")
                say("  viewer         no display found: recording only" if "no display" in text
                    else "  viewer         native Rerun viewer (live)")
        url = plan.paths["rerun_url"]
        say(f"  live gRPC      {url}   (another viewer: {bin_dir}/rerun --connect {url})")
        say(f"  Zenoh router   {plan.paths['connect']}   (keys mas/{plan.run_id}/...)")
        say(f"  security       {security}")
        if not o.insecure:
            say(f"  change a link  {bin_dir}/netem admin --run-id {plan.run_id} --connect "
                f"{plan.paths['connect']} --tls-dir {plan.paths['tls_dir']} set_link obs/1/2 "
                "'{\"loss\": null}'")
        say(f"  epoch          {epoch_ns} ({epoch_note}; the same --run-id and --epoch-ns join "
            "this run)")
        say("Ctrl-C stops everything.")

    def _finish(self, plan, scn, sup: Supervisor) -> int:
        o, rd = self.opts, self.run_dir
        logs = rd / "logs"
        _write_atomic(rd / "faults.json", json.dumps(sup.faults_record()) + "\n")
        has_viewer = "viewer" in plan.roles
        keep = o.keep_viewer or (has_viewer and o.viewer != "none" and sys.stdin.isatty())
        # the run's work first (stop group 0): the sink and the routers stay for the viewer
        sup.stop([p.role for p in plan.processes if p.stop_group == 0])
        late = []
        for r in plan.roles:
            st = sup.status.status(r) or {}
            if isinstance(st.get("late"), (int, float)):
                late.append(f"    {r}: started {st['late']:.3f} s (scenario) after the epoch")
        if late:
            note("some processes started after the epoch (a loaded host; raise --start-delay):")
            print("\n".join(late), file=sys.stderr)
        status = 0
        verdict = None
        verdict_rc = 0
        bin_dir = Path(sys.executable).parent
        if "monitor" in plan.roles:
            summary = rd / "summary.json"
            if not summary.is_file():
                raise RunFailed(f"the monitor exited without writing {summary}")
            self.say()
            self.say(f"== live run: monitor summary ({summary})")
            self.say(_summary_table(summary))
            if o.compare:
                self.say()
                self.say("== offline prediction: agentd simulate (same scenario, gains, "
                         "duration, time scale)")
                sim = [str(bin_dir / "agentd"), "simulate", o.scenario, "--gains",
                       plan.paths["gains"], "--duration", f"{plan.duration:g}", "--time-scale",
                       f"{plan.time_scale:g}", "--out", str(rd / "simulation"), "--no-plots"]
                if sup.faults_record():
                    sim += ["--faults-executed", str(rd / "faults.json")]
                if self._logged(sim, logs / "simulate.log") == 0:
                    self.say("== simulation vs live run: agentd compare")
                    a = str(rd / "simulation" / f"{scn.name}.summary.json")
                    r = subprocess.run([str(bin_dir / "agentd"), "compare", a, str(summary)],
                                       capture_output=True, text=True)
                    self.out.write(r.stdout)
                    self.out.flush()
                    sys.stderr.write(r.stderr)
                    (rd / "comparison.txt").write_text(r.stdout)
                    status = r.returncode
                    r = subprocess.run([str(bin_dir / "agentd"), "compare", "--json", a,
                                        str(summary)], capture_output=True, text=True)
                    (rd / "comparison.json").write_text(r.stdout)
                    verdict, verdict_rc = self._verdict(plan)
                    self._figure(summary, Path(a), scn)
                else:
                    print(_tail(logs / "simulate.log"), file=sys.stderr)
                    note(f"agentd simulate failed (log: {logs}/simulate.log)")
                    status = 1
        self.say()
        self.say(f"run {plan.run_id} finished: {rd}")
        if verdict:
            self.say(verdict)
            if verdict_rc and not status:
                status = verdict_rc
        if keep and has_viewer and o.viewer != "none":
            self.finished = status
            self.say("The viewer keeps serving the recording; Ctrl-C to stop it.")
            while sup.alive("viewer"):
                time.sleep(1)
        return status

    def _figure(self, summary: Path, predicted: Path | None, scn) -> None:
        """``figures/tracking.png``: live against predicted, faults shaded; and
        ``figures/delays.png``: per in-link the measured age against the profile (never
        fatal)."""
        from agentd.plots import plot_delays, plot_run

        try:
            pred = json.loads(predicted.read_text()) if predicted and predicted.is_file() \
                else None
            out = plot_run(json.loads(summary.read_text()), pred,
                           self.run_dir / "figures" / "tracking.png",
                           title=f"{scn.name}: tracking error ||y_i - y_0||, RMS per 0.5 s, "
                                 "live and predicted")
            self.say(f"figure: {out}")
            out = plot_delays(json.loads(summary.read_text()), scn,
                              self.run_dir / "figures" / "delays.png",
                              title=f"{scn.name}: delay per in-link, measured by the receiver "
                                    "and as the profile says")
            self.say(f"figure: {out}")
        except (OSError, ValueError, KeyError) as exc:
            note(f"the run's figure was not drawn: {exc}")

    def _verdict(self, plan) -> tuple[str | None, int]:
        import io

        from agentd.control import verdictcmd

        buf = io.StringIO()
        rd = self.run_dir
        rc = verdictcmd.main([str(rd / "comparison.json"), str(rd / "summary.json"),
                              f"{self.opts.tolerance:g}", f"{plan.time_scale:g}",
                              str(rd / "stats"), self.opts.scenario], out=buf)
        line = buf.getvalue().strip()
        faults = self.sup.faults_record() if self.sup else []
        unplanned = [f for f in faults if f.get("index") is None]
        if line and unplanned:
            line += "; " + "; ".join(
                f"{f['target']} {'crashed' if f['cause'] == 'crash' else 'hung'} at "
                f"t={f['at']:.1f}, back at " + (f"t={f['back']:.1f}" if f["back"] is not None
                                                else "never") + " (in the prediction)"
                for f in unplanned)
        return line or None, rc
