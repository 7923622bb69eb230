"""publisher -> netem (real process) -> subscriber over real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest
# A hard dependency: a missing zenoh fails here, it never skips.  The test side
# talks raw Zenoh on purpose: the proxy (through mascore.bus) is checked against
# an independent client, not against the same seam.
import zenoh

from mascore import wire
from mascore.bus import open_router, zenoh_config
from scenario.links import parse_links
from netem.stress import free_port

pytestmark = pytest.mark.multiprocess


SCENARIO = """
name = "it"
seed = 11
[runtime]
publish_hz = 200.0
duration = 60.0

[[links]]
kind = "obs"
src = 1
dst = 2
profile = { kind = "sin", offset = 0.3, amp = 0.2, omega = 8.0 }
ordering = "exact"

[[links]]
kind = "obs"
src = 1
dst = 3
profile = { kind = "sin", offset = 0.3, amp = 0.2, omega = 8.0 }
ordering = "fifo"

[[links]]
kind = "act"
src = 2
dst = 2
profile = { kind = "constant", value = 0.05 }
"""


class Net:
    """A router, a test session, and netem processes on a free loopback port."""

    def __init__(self, tmp_path):
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.router = open_router(listen=(self.ep,))
        self.sess = zenoh.open(zenoh_config("client", connect=(self.ep,)))
        self.run = f"it{os.getpid()}"
        self.epoch = time.time_ns()
        self.scn = tmp_path / "it.toml"
        self.epoch_file = tmp_path / "epoch"
        self.scn.write_text(SCENARIO)
        data = __import__("tomllib").loads(SCENARIO)
        self.links = {l.name: l for l in parse_links(data["links"], base_dir=None, seed=11)}
        self.procs = []
        self.stats = {}
        self.got = []
        self.lock = threading.Lock()
        # The floor of the release lateness: this router's bare one-way latency, from the
        # test's session to a second one, sampled while a series runs (publish_series).
        self.bare = zenoh.open(zenoh_config("client", connect=(self.ep,)))
        self.bare_key = f"mas/{self.run}/bare"
        self.bare_ns: list[int] = []
        self.probes: list[threading.Thread] = []
        self._subs = [
            self.sess.declare_subscriber(wire.link_expr(self.run), self._on_link),
            self.sess.declare_subscriber(wire.stats_expr(self.run), self._on_stats),
            self.bare.declare_subscriber(self.bare_key, self._on_bare),
        ]

    def _on_bare(self, sample):
        t = time.time_ns()
        with self.lock:
            self.bare_ns.append(t - int(sample.payload.to_bytes()))

    def bare_p50_ms(self) -> float:
        with self.lock:
            lat = sorted(self.bare_ns)
        assert len(lat) >= 20, f"only {len(lat)} bare samples"
        return lat[len(lat) // 2] * 1e-6

    def _on_link(self, sample):
        t = time.time_ns()
        with self.lock:    # netem's bundles split into what each link delivered
            for kind, src, dst, p in wire.deliveries(str(sample.key_expr),
                                                     sample.payload.to_bytes()):
                self.got.append((wire.link_key(self.run, kind, src, dst), t, p))

    def _on_stats(self, sample):
        d = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        with self.lock:
            self.stats[d["shard"]] = d

    def start_netem(self, shard="0/1", *extra, wait_epoch=False):
        """A netem process, once it announced its shard.  ``wait_epoch``: it is started
        with ``--epoch-file`` and given the epoch (now, which becomes ``self.epoch``)
        only once it says it is ready, so that its start-up (Python, Zenoh, the
        connection) happens before scenario time 0, however slow the host."""
        when = (["--epoch-file", str(self.epoch_file)] if wait_epoch
                else ["--epoch-ns", str(self.epoch)])
        cmd = [sys.executable, "-m", "netem.cli", "run", str(self.scn), "--run-id", self.run,
               *when, "--time-scale", "1", "--connect", self.ep,
               "--shard", shard, "--stats-period", "0.2", *extra]
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(p)
        if wait_epoch:
            said = []

            def until_ready():
                for line in p.stdout:
                    said.append(line)
                    if "ready, waiting for the epoch" in line:
                        return

            reader = threading.Thread(target=until_ready, daemon=True)
            reader.start()
            reader.join(30)        # a guard against a hang only
            assert said and "ready" in said[-1], ("netem never got ready", said, p.poll())
            self.epoch = time.time_ns()
            tmp = self.epoch_file.with_suffix(".tmp")
            tmp.write_text(f"{self.epoch}\n")
            os.replace(tmp, self.epoch_file)
        deadline = time.monotonic() + 30
        while shard not in self.stats:
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline, "netem did not announce itself"
            time.sleep(0.05)
        return p

    def stop_netem(self, p):
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
        return p.returncode, out, err

    def now_ns(self):
        return time.time_ns() - self.epoch

    def close(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
        for probe in self.probes:
            probe.finish(0.0)
            probe.join(10.0)
        for s in self._subs:
            s.undeclare()
        self.bare.close()
        self.sess.close()
        self.router.close()


@pytest.fixture
def net(tmp_path):
    n = Net(tmp_path)
    try:
        yield n
    finally:
        n.close()


class BareProbe(threading.Thread):
    """Puts the send time on ``net.bare_key`` every 5 ms, from the start of a series
    to 0.6 s (the largest delay, 0.5 s, and some) after its last message: the bare
    transport's latency over the same router, at the same moments as netem's releases."""

    def __init__(self, net, period=0.005):
        super().__init__(daemon=True)
        self.net, self.period = net, period
        self.stop_at = float("inf")

    def run(self):
        pub = self.net.sess.declare_publisher(self.net.bare_key)
        while time.monotonic() < self.stop_at:
            pub.put(str(time.time_ns()).encode())
            time.sleep(self.period)
        pub.undeclare()

    def finish(self, after_s=0.6):
        self.stop_at = time.monotonic() + after_s


def publish_series(net, n=200, period=0.005, garbage=True):
    probe = BareProbe(net)
    net.probes.append(probe)
    probe.start()
    pub_obs = net.sess.declare_publisher(wire.raw_key(net.run, "obs", 1))
    pub_act = net.sess.declare_publisher(wire.raw_key(net.run, "act", 2))
    time.sleep(0.3)
    for k in range(n):
        pub_obs.put(wire.pack(net.run, "obs", 1, k, net.now_ns(), [0.1 * k, 1.0]))
        if k % 10 == 0:
            pub_act.put(wire.pack(net.run, "act", 2, k // 10, net.now_ns(), [0.5]))
        if garbage and k % 4 == 0:
            pub_obs.put(msgpack.packb([1, 2, 3]))                                 # not a map
            pub_obs.put(wire.pack(net.run, "obs", 1, k, net.now_ns() + 10**11, [1.0]))  # future
            pub_obs.put(msgpack.packb({"v": 1, "run": net.run, "k": "obs", "src": 1}))  # no t
        time.sleep(period)
    pub_obs.undeclare()
    pub_act.undeclare()
    probe.finish()


def check_delays(net, name, expect_n, fifo=False):
    """Every message delivered once, never early, and following the profile.

    Timing precision is measured by bench/bench_netem.py; here the bounds hold
    on a loaded 2-core host and still tell the profile apart from a wrong one:
    the median lateness must be within 10 times the bare transport's median
    latency over the same router, measured meanwhile (taken as at least 0.5 ms),
    and the measured delays must follow the expected ones with slope ~1.
    Checked by breaking the release loop to sleep 8 ms before each release: it
    fails.
    """
    spec = net.links[name]
    key = wire.link_key(net.run, spec.kind, spec.src, spec.dst)
    with net.lock:
        rows = [(t, p) for k, t, p in net.got if k == key]
    assert len(rows) == expect_n
    order = []
    recs = []
    for t_recv, p in rows:
        env = wire.decode(p)
        order.append(env.seq)
        target = net.epoch + env.t_ns + int(spec.profile.tau(env.t_ns * 1e-9) * 1e9)
        recs.append((env.seq, t_recv, target, net.epoch + env.t_ns))
    assert len(set(order)) == expect_n
    if fifo:  # never before the previous message: target = max(own, previous release)
        recs.sort()
        prev = 0
        for i, (q, t_recv, target, sent) in enumerate(recs):
            prev = max(prev, target)
            recs[i] = (q, t_recv, prev, sent)
    errs = sorted((t_recv - target) * 1e-6 for _, t_recv, target, _ in recs)
    assert errs[0] >= -0.05, f"{name}: released {errs[0]:.3f} ms early"
    # The median lateness, on a fifo link of the messages that went on their own time
    # (due after the previous one arrived): one late release, a preempted netem, would
    # otherwise count again for each message queued behind it.
    late = sorted((t_recv - target) * 1e-6 for i, (_, t_recv, target, _) in enumerate(recs)
                  if not fifo or i == 0 or target > recs[i - 1][1])
    assert len(late) >= min(expect_n, 10), f"{name}: {len(late)} messages on their own time"
    p50, bare = late[len(late) // 2], net.bare_p50_ms()
    assert p50 < 10 * max(bare, 0.5), f"{name}: median lateness {p50:.2f} ms, bare {bare:.2f} ms"
    want = np.array([(target - sent) * 1e-9 for _, _, target, sent in recs])
    got = np.array([(t_recv - sent) * 1e-9 for _, t_recv, _, sent in recs])
    if want.std() > 0.01:
        slope = np.polyfit(want, got, 1)[0]
        assert 0.85 < slope < 1.15, f"{name}: measured delay / profile slope {slope:.3f}"
        assert np.corrcoef(want, got)[0, 1] > 0.9
    return order


@pytest.mark.parametrize("receive", ["callback", "channel"])
def test_end_to_end_delays_ordering_and_bad_input(net, receive):
    p = net.start_netem("0/1", "--receive", receive)
    publish_series(net)
    time.sleep(1.0)
    order_exact = check_delays(net, "obs/1/2", 200)
    order_fifo = check_delays(net, "obs/1/3", 200, fifo=True)
    check_delays(net, "act/2/2", 20)
    # 0.3 + 0.2 sin 8 t falls at up to 1.6 s/s: exact overtakes, fifo keeps order.
    assert order_exact != sorted(order_exact)
    assert order_fifo == sorted(order_fifo)
    time.sleep(0.3)
    st = net.stats["0/1"]
    assert st["rejected"]["not_map"] == 50
    assert st["rejected"]["future_time"] == 50
    assert st["rejected"]["missing_field"] == 50
    l12 = st["links"]["obs/1/2"]
    assert l12["in"] == 200 and l12["out"] == 200 and l12["malformed"] == 150
    assert l12["reordered"] > 0 and st["links"]["obs/1/3"]["reordered"] == 0
    rc, out, err = net.stop_netem(p)
    assert rc == 0, err
    assert "obs/1/2" in out and "reord" in out


def test_admin_queryable_over_zenoh(net):
    p = net.start_netem()
    key = wire.admin_key(net.run)

    def ask(req):
        replies = list(net.sess.get(key, payload=json.dumps(req).encode() if req else None,
                                    timeout=5.0))
        return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    (r,) = ask(None)
    assert r["ok"] and [l["kind"] + str(l["dst"]) for l in r["links"]] == ["obs2", "obs3", "act2"]
    (r,) = ask({"op": "set_profile", "link": "obs/1/2",
                "profile": {"kind": "sin", "offset": 0.1, "amp": 0.1, "omega": "fast"}})
    assert r == {"ok": False, "error": "profile.omega: must be a finite number, got 'fast'"}
    (r,) = ask({"op": "set_profile", "link": "obs/1/2",
                "profile": {"kind": "constant", "value": 0.02}})
    assert r["ok"] and r["link"]["profile"] == {"kind": "constant", "value": 0.02}
    # New messages follow the new profile, measured on the receiver's side.
    net.links["obs/1/2"] = net.links["obs/1/2"].replace(profile=__import__(
        "scenario.profiles", fromlist=["Constant"]).Constant(0.02))
    publish_series(net, n=50, garbage=False)
    time.sleep(0.5)
    check_delays(net, "obs/1/2", 50)
    rc, _, err = net.stop_netem(p)
    assert rc == 0, err


def ask(net, req):
    """The replies to one admin request (JSON) over the test's Zenoh session."""
    replies = list(net.sess.get(wire.admin_key(net.run), payload=json.dumps(req).encode(),
                                timeout=5.0))
    return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]


def wait_stats(net, pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while True:
        with net.lock:
            st = net.stats.get("0/1")
        if st is not None and pred(st["links"]):
            return st["links"]
        assert time.monotonic() < deadline, f"stats never matched: {st and st['links']}"
        time.sleep(0.05)


def test_set_link_over_zenoh_changes_loss(net):
    p = net.start_netem()
    bad = {"loss": {"model": "bernoulli", "p": 1.5}}
    (r,) = ask(net, {"op": "set_link", "link": "obs/1/2", "table": bad})
    assert r == {"ok": False, "error": "table.loss.p: must be a probability in [0, 1], got 1.5"}
    (r,) = ask(net, {"op": "set_link", "link": "obs/1/2",
                     "table": {"loss": {"model": "bernoulli", "p": 1.0}}})
    assert r["ok"] and r["link"]["loss"] == {"model": "bernoulli", "p": 1.0}
    assert r["link"]["profile"] == net.links["obs/1/2"].profile.to_table()   # kept
    publish_series(net, n=50, garbage=False)
    links = wait_stats(net, lambda l: l["obs/1/3"]["out"] == 50)
    assert links["obs/1/2"]["in"] == 50 and links["obs/1/2"]["dropped_loss"] == 50
    assert links["obs/1/2"]["out"] == 0 and links["obs/1/3"]["dropped_loss"] == 0
    # Loss off again (null: the file's default): delivered, on the same profile.
    (r,) = ask(net, {"op": "set_link", "link": "obs/1/2", "table": {"loss": None}})
    assert r["ok"] and "loss" not in r["link"]
    publish_series(net, n=50, garbage=False)
    time.sleep(0.6)
    check_delays(net, "obs/1/2", 50)                 # the 50 lost ones never came
    with net.lock:
        n13 = sum(k == wire.link_key(net.run, "obs", 1, 3) for k, _, _ in net.got)
    assert n13 == 100                                # (both series number from 0)
    links = wait_stats(net, lambda l: l["obs/1/2"]["out"] == 50)
    assert links["obs/1/2"]["in"] == 100 and links["obs/1/2"]["dropped_loss"] == 50
    rc, _, err = net.stop_netem(p)
    assert rc == 0, err


def test_two_shards_split_by_receiver(net):
    p0 = net.start_netem("0/2")
    p1 = net.start_netem("1/2")
    publish_series(net, n=100, garbage=False)
    time.sleep(1.0)
    # dst 2 (obs/1/2, act/2/2) on shard 0, dst 3 (obs/1/3) on shard 1; each delivered once.
    check_delays(net, "obs/1/2", 100)
    check_delays(net, "obs/1/3", 100, fifo=True)
    check_delays(net, "act/2/2", 10)
    time.sleep(0.3)
    assert set(net.stats["0/2"]["links"]) == {"obs/1/2", "act/2/2"}
    assert set(net.stats["1/2"]["links"]) == {"obs/1/3"}
    for p in (p0, p1):
        assert net.stop_netem(p)[0] == 0


def test_bad_scenario_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO.replace("omega = 8.0", "omega = \"x\"", 1))
    r = subprocess.run([sys.executable, "-m", "netem.cli", "run", str(bad), "--run-id", "x",
                        "--epoch-ns", "0", "--connect", "tcp/127.0.0.1:1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert r.stderr.strip() == "netem: links[0].profile.omega: must be a finite number, got 'x'"
    r = subprocess.run([sys.executable, "-m", "netem.cli", "run", str(tmp_path / "nope.toml"),
                        "--run-id", "x"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_stress_command_reports_and_enforces_budget():
    base = [sys.executable, "-m", "netem.cli", "stress", "--links", "4", "--rate", "400",
            "--duration", "2", "--warmup", "0.5", "--profile", "constant:0.02"]
    r = subprocess.run(base + ["--budget-p99-ms", "5000"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "sent 800, received 800, lost 0" in r.stdout
    assert "release error (receiver - target)" in r.stdout
    r = subprocess.run(base + ["--budget-p99-ms", "0.000001"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1 and "BROKEN" in r.stdout
    r = subprocess.run(base + ["--profile", "sin:1,2"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("netem: --profile: expected")


def test_stress_with_loss_and_duplication_passes_and_reports_them():
    loss = '{"model": "bernoulli", "p": 0.2}'
    r = subprocess.run([sys.executable, "-m", "netem.cli", "stress", "--links", "2", "--rate",
                        "400", "--duration", "2", "--warmup", "0.5", "--profile",
                        "constant:0.02", "--loss", loss, "--duplicate", "0.05",
                        "--budget-p99-ms", "5000", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(next(l for l in r.stdout.splitlines() if l.startswith("{")))
    assert res["sent"] == 800 and res["proxy_in"] == 800
    assert 100 < res["dropped_loss"] < 220                  # 20 % of 800, give or take
    assert res["lost"] == 0 and res["received"] == 800 - res["dropped_loss"]
    assert 10 < res["proxy_duplicated"] == res["duplicates"] < 70 and res["missing_copies"] == 0
    assert res["loss_configured"] == 0.2 and res["error_source"] == "receiver"
    out = r.stdout
    assert "impairments on every link: loss model=bernoulli p=0.2, duplicate 0.05" in out
    assert f"lost 0 (unexpected; {res['dropped_loss']} dropped by the configured loss)" in out
    assert (f"loss: configured 20.00 % (long-run mean), proxy dropped {res['dropped_loss']} "
            f"of 800 ({res['dropped_loss'] / 8:.2f} %)") in out
    assert "duplication: configured 5.00 %" in out and "(0 missing)" in out
    assert "against the jitter-free target" in out and "no unexpected loss: within ok" in out


def test_no_router_is_one_line_exit_1(tmp_path):
    ok = tmp_path / "ok.toml"
    ok.write_text(SCENARIO)
    r = subprocess.run([sys.executable, "-m", "netem.cli", "run", str(ok), "--run-id", "x",
                        "--connect", f"tcp/127.0.0.1:{free_port()}"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stderr.strip().startswith(
        "netem: --connect: cannot open a Zenoh client session with tcp/127.0.0.1:")
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args, msg", [
    (["--trace", "/nonexistent/dir/t.csv"], "netem: --trace: cannot write"),
    (["--rerun-url", "notaurl"], "netem: --rerun-url: "),
    (["--shard", "2/2"], "netem: --shard: need 0 <= K < N, got '2/2'"),
    (["--time-scale", "0.5"], "netem: --time-scale: must be a number >= 1, got 0.5"),
    (["--run-id", "a/b"], "netem: --run-id: must be a non-empty key chunk"),
])
def test_bad_options_exit_2(tmp_path, args, msg):
    ok = tmp_path / "ok.toml"
    ok.write_text(SCENARIO)
    cmd = [sys.executable, "-m", "netem.cli", "run", str(ok), "--run-id", "x",
           "--connect", f"tcp/127.0.0.1:{free_port()}", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().startswith(msg) and len(r.stderr.strip().splitlines()) == 1


PAPER_24 = """
name = "paper24"
seed = 3
semantics = "paper"
[runtime]
tick_hz = 200.0
publish_hz = 100.0
duration = 120.0

[[links]]
kind = "obs"
src = 2
dst = 4
profile = { kind = "sin", offset = 6.0, amp = 4.0, omega = 2.0 }
"""


def test_paper_semantics_age_on_link_2_to_4_follows_tau(tmp_path):
    """Real netem process, real Zenoh: agent 2's samples every publication period P on
    the paper's link 2 -> 4 (tau = 6 + 4 sin 2t, |d tau/dt| up to 8), time scale 10.
    At every delivery, the sample is the one due at netem's grid instant g (the last one
    before the arrival): its send time lies in (g - tau(g) - P, g - tau(g)], i.e. the
    receiver's age at g follows tau(g) within one publication period, plus the transport
    (a delivery that arrives after the next grid instant counts against that one: the
    transport's p99 must stay under P for the check to hold at p99)."""
    scale = 10.0
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run = f"p24{os.getpid()}"
    scn = tmp_path / "p24.toml"
    scn.write_text(PAPER_24)
    period_ns = int(scale * 1e9 / 100.0)                 # scenario ns between samples
    got = []
    lock = threading.Lock()
    with open_router(listen=(ep,)):
        sess = zenoh.open(zenoh_config("client", connect=(ep,)))
        try:
            def on(sample):
                t = time.time_ns()
                for kind, src, dst, p in wire.deliveries(str(sample.key_expr),
                                                         sample.payload.to_bytes()):
                    with lock:
                        got.append((t, wire.decode(p).t_ns))

            sub = sess.declare_subscriber(wire.in_key(run, 4), on)
            epoch = time.time_ns() + int(3e9)
            proc = subprocess.Popen(
                [sys.executable, "-m", "netem.cli", "run", str(scn), "--run-id", run,
                 "--epoch-ns", str(epoch), "--time-scale", str(scale), "--connect", ep],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                pub = sess.declare_publisher(wire.raw_key(run, "obs", 2))
                while time.time_ns() < epoch:
                    time.sleep(0.001)
                k = 0
                end = epoch + int(8e9)                    # 80 s of scenario time
                while time.time_ns() < end:
                    t_ns = k * period_ns
                    wall = epoch + int(t_ns / scale)
                    time.sleep(max(0.0, (wall - time.time_ns()) * 1e-9))
                    pub.put(wire.pack(run, "obs", 2, k, t_ns, [0.0, 0.0]))
                    k += 1
                time.sleep(0.3)
                pub.undeclare()
            finally:
                proc.send_signal(signal.SIGINT)
                out, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err
            sub.undeclare()
        finally:
            sess.close()
    assert len(got) > 500                                 # about one per grid instant
    arr = np.array(got, dtype=float)
    t_arr = (arr[:, 0] - epoch) * scale                     # scenario ns at arrival
    sent = arr[:, 1]
    offset = int(scale * 1e9 / 200.0) // 2                  # half a tick (tick_hz 200)
    g = np.floor((t_arr - offset) / period_ns) * period_ns + offset   # netem's last instant
    tau = (6.0 + 4.0 * np.sin(2.0 * g * 1e-9)) * 1e9
    slack = (g - tau) - sent                                # 0 <= slack < P when exact
    ok = (slack >= -1e6) & (slack < period_ns + 1e6)
    assert ok.mean() >= 0.99, (ok.mean(), np.percentile(slack, [1, 50, 99]) / 1e9)
    # where t - tau(t) runs backwards, so did the delivered send times
    assert np.sum(np.diff(sent) < 0) > 50
    # the age at each grid instant follows tau there within one period
    age = g - sent
    assert np.percentile(np.abs(age - tau - period_ns / 2), 99) <= period_ns / 2 + 1e6
