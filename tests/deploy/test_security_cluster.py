"""The secure mode of deploy/run_cluster.sh against real attackers, all real processes.

During a live paper run (time scale 20): a process without a certificate
cannot connect; a process holding follower 3's certificate that publishes as
the leader (on ``raw/obs/0``) is dropped at the router, so no follower accepts
one more leader message than the leader sent; ``netem admin set_link`` is
refused for an agent's identity and works for ``operator``.  Then a rogue
publisher floods every in-key and raw key at 5,000 msg/s, once in secure mode
(its own valid certificate, no rights: nothing reaches anyone) and once in
insecure mode (the agents count and drop what fails validation; the forged
leader messages among them are accepted, which is why the secure mode
exists); no process may crash in either.  Each follower's stats carry the largest
``|x|`` it accepted per in-link (``max_abs``): the forged state, ``[5, 5]``, never
reaches a model in secure mode and does in insecure mode.  Checked by breaking the
router's access control (agent ``i`` allowed to put ``raw/*/*``, not only ``raw/*/i``):
the first test then fails on follower 1's ``max_abs == 5.0``, while its count check
(1285 accepted, fewer than the leader sent) still passed.  The flood's CPU and lateness cost is
printed (``pytest -s``) and recorded in docs/security.md.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deploy_testlib import BIN, REPO, SCENARIO, grep, grep_log, kill_leftovers, load_json, ports, read_pids, \
    start_cluster, wait_for

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

ROGUE = REPO / "bench" / "rogue_publisher.py"
#: The forged leader state bench/rogue_publisher.py publishes (--forge-as 0), and a bound
#: of the real leader's |x| in scenario (a) (x0 = [1, 0.8]; x1 -> 1.8, x2 -> 0).
FORGED_ABS = 5.0
LEADER_MAX_ABS = 1.81
HZ = os.sysconf("SC_CLK_TCK")


def _followers_fed_by(src: int) -> list[int]:
    from scenario import load_scenario

    return sorted(lk.dst for lk in load_scenario(SCENARIO).links if lk.kind == "obs" and lk.src == src)


def _env(run_dir: Path) -> dict:
    f = run_dir / "run.env"
    return dict(ln.split("=", 1) for ln in f.read_text().splitlines() if "=" in ln) if f.exists() else {}


def _start(tmp_path: Path, slot: int, extra: list[str], duration: int = 300):
    run_dir = tmp_path / "run"
    rp, gp, wp = ports(slot)
    log = tmp_path / "run_cluster.out"
    p = start_cluster(["--time-scale", "20", "--duration", str(duration), "--viewer", "none",
                       "--no-compare", "--run-dir", str(run_dir), "--router-port", str(rp),
                       "--grpc-port", str(gp), "--web-port", str(wp), *extra], log)
    try:
        wait_for(lambda: p.poll() is not None or grep(log, r"^Ctrl-C stops everything"), 240,
                 "the run to start")
        assert p.poll() is None, log.read_text()[-3000:]
        env = _env(run_dir)
        epoch_s = int(env["epoch_ns"]) * 1e-9
        wait_for(lambda: time.time() > epoch_s + 1.0, 60, "the epoch")
    except BaseException:
        kill_leftovers(run_dir, p)
        raise
    return p, run_dir, log, env, rp


def _finish(p, run_dir: Path, log: Path, timeout: float = 240) -> None:
    try:
        rc = p.wait(timeout=timeout)
    finally:
        kill_leftovers(run_dir, p)
    assert rc == 0, log.read_text()[-4000:]


def _stats(run_dir: Path) -> dict[int, dict]:
    return {int(f.stem[5:]): load_json(f) for f in (run_dir / "stats").glob("agent*.json")}


def _certs(tmp_path: Path, run_id: str, *extra: str) -> Path:
    d = tmp_path / "tls"
    args = [str(BIN / "agentd"), "certs", str(SCENARIO), "--run-id", run_id, "--tls-dir", str(d)]
    for e in extra:
        args += ["--extra-identity", e]
    subprocess.run(args, check=True, capture_output=True, timeout=60)
    return d


def _rogue(env: dict, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROGUE), str(SCENARIO), "--run-id", env["run_id"], "--connect",
         env["connect"], "--epoch-ns", env["epoch_ns"], "--time-scale", env["time_scale"], *args],
        capture_output=True, text=True, timeout=timeout, cwd=REPO)


def _admin(env: dict, tls: Path | None, identity: str | None, *req: str):
    args = [str(BIN / "netem"), "admin", "--run-id", env["run_id"], "--connect", env["connect"],
            "--timeout", "3", *req]
    if tls is not None:
        args += ["--tls-dir", str(tls)]
    if identity is not None:
        args += ["--identity", identity]
    return subprocess.run(args, capture_output=True, text=True, timeout=60)


def test_secure_run_refuses_strangers_spoofers_and_agents_admin(tmp_path):
    run_id = f"sec{os.getpid()}"
    tls = _certs(tmp_path, run_id)
    p, run_dir, log, env, rp = _start(tmp_path, 15, ["--tls-dir", str(tls)])
    try:
        assert env["connect"] == f"tls/127.0.0.1:{rp}" and env["tls_dir"] == str(tls)
        assert grep_log(run_dir / "logs" / "netem.log",
                        r"^netem: router listening on tls/.*access control")
        # 1. no certificate: no session, whether over TLS or plain TCP (exit 2, one line)
        for ep in (env["connect"], f"tcp/127.0.0.1:{rp}"):
            r = _admin({**env, "connect": ep}, None, None, "get")
            assert r.returncode == 2 and "cannot open a Zenoh client session" in r.stderr, r
        # 2. follower 3's certificate, publishing well-formed leader messages on raw/obs/0
        r = _rogue(env, "--tls-dir", str(tls), "--identity", "agent3", "--forge-as", "0",
                   "--forge-only", "--rate", "1000", "--duration", "3")
        assert r.returncode == 0, r.stderr
        forged = json.loads(r.stdout.strip().splitlines()[-1])["sent"]
        assert forged > 1500, r.stdout
        # 3. set_link: refused for an agent, done for the operator
        req = ("set_link", "obs/0/1", '{"loss": {"model": "bernoulli", "p": 0.0}}')
        r = _admin(env, tls, "agent1", *req)
        assert r.returncode == 1 and "no reply" in r.stderr and not r.stdout, r
        r = _admin(env, tls, "operator", *req)
        assert r.returncode == 0, r
        reply = json.loads(r.stdout.splitlines()[0])
        assert reply["ok"] and reply["link"]["loss"] == {"model": "bernoulli", "p": 0.0}, reply
        r = _admin(env, tls, None, "get")          # --identity defaults to operator
        assert r.returncode == 0 and '"loss": {"model": "bernoulli", "p": 0.0}' in r.stdout, r
    except BaseException:
        kill_leftovers(run_dir, p)
        raise
    _finish(p, run_dir, log)
    st = _stats(run_dir)
    sent0 = st[0]["published"]["obs"]
    for i in _followers_fed_by(0):
        got = st[i]["wire"]["links"]["obs_0"]
        # nothing forged reached a follower's model: the forged state is [5, 5], the
        # leader's never leaves |x| <= 1.8 (x0 = [1, 0.8], x' = [x2, -x2]); a count alone
        # cannot tell (a paper link releases one sample per grid instant, so a forged
        # sample that got through would replace a real one, not add to the count)
        assert 0 < got["accepted"] <= sent0, (i, got["accepted"], sent0, forged)
        assert 0.5 < got["max_abs"] <= LEADER_MAX_ABS, (i, got)
        assert st[i]["wire"]["total_rejected"] == 0, st[i]["wire"]


class _Cpu:
    """CPU % of one core of each role's process (and its children) over a window."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids

    @staticmethod
    def _ticks(pid: int) -> int:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
            return int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])
        except (OSError, IndexError, ValueError):
            return 0

    def measure(self, seconds: float) -> dict[str, float]:
        a, t0 = {r: self._ticks(q) for r, q in self.pids.items()}, time.monotonic()
        time.sleep(seconds)
        b, dt = {r: self._ticks(q) for r, q in self.pids.items()}, time.monotonic() - t0
        return {r: round(100.0 * (b[r] - a[r]) / HZ / dt, 1) for r in self.pids}


def _flood(tmp_path: Path, slot: int, secure: bool) -> dict:
    tmp_path.mkdir(parents=True, exist_ok=True)
    run_id = f"fl{'s' if secure else 'i'}{os.getpid()}"
    extra = ["--run-id", run_id]
    if secure:
        tls = _certs(tmp_path, run_id, "rogue")
        extra += ["--tls-dir", str(tls)]
        who = ["--tls-dir", str(tls), "--identity", "rogue"]
    else:
        extra += ["--insecure"]
        who = ["--forge-as", "0"]          # insecure: anyone may claim to be the leader
    p, run_dir, log, env, _ = _start(tmp_path, slot, extra, duration=400)
    try:
        if not secure:
            assert grep(log, r"--insecure: plain TCP without authentication"), log.read_text()
            assert env["connect"].startswith("tcp/") and not env["tls_dir"]
        roles = {r: q for r, q in read_pids(run_dir).items() if r != "viewer"}
        cpu = _Cpu(roles)
        quiet = cpu.measure(4.0)
        rogue = subprocess.Popen(
            [sys.executable, str(ROGUE), str(SCENARIO), "--run-id", env["run_id"], "--connect",
             env["connect"], "--epoch-ns", env["epoch_ns"], "--time-scale", env["time_scale"],
             "--rate", "5000", "--duration", "8", *who],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        time.sleep(1.0)
        flood = cpu.measure(6.0)
        out, err = rogue.communicate(timeout=60)
        assert rogue.returncode == 0, err
        sent = json.loads(out.strip().splitlines()[-1])
    except BaseException:
        kill_leftovers(run_dir, p)
        raise
    _finish(p, run_dir, log)
    st = _stats(run_dir)
    return {"sent": sent, "quiet": quiet, "flood": flood, "stats": st,
            "summary": load_json(run_dir / "summary.json")}


def _report(name: str, res: dict) -> None:
    st = res["stats"]
    print(f"\n{name}: rogue sent {res['sent']['sent']} messages at {res['sent']['rate']:.0f}/s "
          f"(its own CPU {res['sent']['cpu_percent']:.0f} %)")
    print(f"  {'process':8} {'cpu quiet %':>11} {'cpu flood %':>11}")
    for r in sorted(res["quiet"]):
        print(f"  {r:8} {res['quiet'][r]:11.1f} {res['flood'][r]:11.1f}")
    print(f"  {'total':8} {sum(res['quiet'].values()):11.1f} {sum(res['flood'].values()):11.1f}")
    for i, s in sorted(st.items()):
        print(f"  agent{i}: lateness p99 {s['lateness_ms']['p99']:.2f} ms, max "
              f"{s['lateness_ms']['max']:.2f} ms, overruns {s['overruns']}, published "
              f"{s['published']['obs']} obs, accepted "
              f"{s['wire']['accepted']}, rejected {s['wire']['total_rejected']}")


def test_rogue_flood_is_denied_in_secure_mode_and_counted_in_insecure_mode(tmp_path):
    sec = _flood(tmp_path / "secure", 16, secure=True)
    _report("secure mode (rogue with its own certificate, no rights)", sec)
    assert sec["sent"]["sent"] > 20_000, sec["sent"]
    for i, s in sec["stats"].items():
        # nothing of the flood reached any agent: not one rejection anywhere
        assert s["wire"]["total_rejected"] == 0, (i, s["wire"])
        assert s["handler_errors"] == 0
    sent0 = sec["stats"][0]["published"]["obs"]
    for i in _followers_fed_by(0):
        got = sec["stats"][i]["wire"]["links"]["obs_0"]
        assert got["accepted"] <= sent0 and got["max_abs"] <= LEADER_MAX_ABS, (i, got)

    ins = _flood(tmp_path / "insecure", 17, secure=False)
    _report("insecure mode (rogue without certificate, forging the leader too)", ins)
    assert ins["sent"]["sent"] > 20_000, ins["sent"]
    total_rejected = sum(s["wire"]["total_rejected"] for s in ins["stats"].values())
    assert total_rejected > 1000, {i: s["wire"]["rejected"] for i, s in ins["stats"].items()}
    for i, s in ins["stats"].items():
        assert s["handler_errors"] == 0, (i, s)
    # the control: without the router's rules the forged leader messages get through.
    # netem delivers a paper link's due sample once per grid instant, so the count to
    # beat is what the same scenario delivered in the secure run (deterministic)
    fed = _followers_fed_by(0)
    assert any(ins["stats"][i]["wire"]["links"]["obs_0"]["accepted"]
               > sec["stats"][i]["wire"]["links"]["obs_0"]["accepted"] + 100 for i in fed), \
        {i: (ins["stats"][i]["wire"]["links"]["obs_0"],
             sec["stats"][i]["wire"]["links"]["obs_0"]["accepted"]) for i in fed}
    # and the forged state itself reached the followers' models (the same check as the
    # secure run's, which it must fail here)
    assert all(ins["stats"][i]["wire"]["links"]["obs_0"]["max_abs"] == FORGED_ABS
               for i in fed), {i: ins["stats"][i]["wire"]["links"]["obs_0"] for i in fed}
    # both runs went to the end: every process exited 0 (run_cluster.sh exit 0), summaries whole
    for res in (sec, ins):
        assert res["summary"]["duration"] >= 395.0
