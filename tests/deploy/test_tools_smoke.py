"""Smoke runs of the maintainers' tools of deploy/, for real and offline:

* ``deploy/verdict.py`` on comparison, summary and stats files written here: exit 0 / 3 / 4 / 2,
  its one line, and the verdict it writes into the summary;
* ``deploy/check_deps.sh --venv`` on this venv (no registry: nothing resolved or
  installed) with one test file;
* ``deploy/lock.sh`` resolving offline (``--offline --no-index --find-links``) from
  metadata-only wheels of this venv's distributions into a file of its own (``-o``): the
  resolution must give back the committed lock's pins.  The pinned uv comes from
  ``.venv-tools`` (lock.sh installs it there when missing; without a registry the test is
  skipped).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from mascore.envcheck import canonical, read_lock

REPO = Path(__file__).resolve().parents[2]
LOCK = REPO / "deploy" / "requirements.lock"


def _env(**extra) -> dict:
    pp = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=str(REPO) + (os.pathsep + pp if pp else ""), **extra)


def _run(cmd, timeout: float, **kw) -> subprocess.CompletedProcess:
    kw.setdefault("env", _env())
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True,
                          timeout=timeout, cwd=kw.pop("cwd", REPO), **kw)


# ---------------------------------------------------------------- verdict.py


def _phase(start, stop, track, obs):
    def d(a, b):
        return {"a": a, "b": b, "rel": None if a is None or b is None else abs(b - a) / a}

    return {"start": start, "stop": stop, "rms_tracking": d(*track), "rms_observer": d(*obs)}


@pytest.fixture
def verdict_inputs(tmp_path):
    cmp = {"agents": {
        "1": {"phases": [_phase(0, 100, (1.0, 1.02), (0.5, 0.5)),
                         _phase(100, 200, (0.4, None), (0.2, None))]},   # only one run got there
        "2": {"phases": [_phase(0, 100, (2.0, 2.01), (1.0, 1.004))]}}}
    c, s = tmp_path / "compare.json", tmp_path / "summary.json"
    c.write_text(json.dumps(cmp))
    s.write_text(json.dumps({"run_id": "smoke", "agents": {}}))
    return c, s


def _verdict(*args):
    return _run([sys.executable, REPO / "deploy" / "verdict.py", *args], 60)


def _stats_dir(tmp_path, p50: float, missed: int) -> Path:
    d = tmp_path / "stats"
    d.mkdir(exist_ok=True)
    (d / "agent1.json").write_text(json.dumps({
        "lateness_ms": {"p50": p50},
        "deliveries": {"links": {"obs_0": {"n": 100, "missed": missed, "added_s": missed * 0.1,
                                           "max_added_s": 0.1}},
                       "wall_ms": {"p99": 1.0}, "slack_ms": 2.5}}))
    return d


def test_verdict_match(verdict_inputs, tmp_path):
    c, s = verdict_inputs
    r = _verdict(c, s, "0.05", "20", _stats_dir(tmp_path, 0.3, 0))
    assert r.returncode == 0, r.stderr
    assert r.stdout == ("live run matches the prediction: worst relative difference 2.00 % "
                        "<= 5 %\n")
    v = json.loads(s.read_text())["verdict"]
    assert json.loads(s.read_text())["run_id"] == "smoke"          # the rest kept
    assert v["match"] is True and v["worst_relative"] == pytest.approx(0.02)
    assert v["where"] == "agent 1 rms_tracking [0, 100)" and v["exit"] == 0
    assert v["host_kept_up"] is True


def test_verdict_no_match_exit_3_and_a_late_host_exit_4(verdict_inputs, tmp_path):
    c, s = verdict_inputs
    r = _verdict(c, s, "0.01", "20", _stats_dir(tmp_path, 0.3, 0))
    assert r.returncode == 3, r.stderr
    assert r.stdout == ("live run does NOT match the prediction: worst relative difference "
                        "2.0 % (agent 1 rms_tracking [0, 100)) > 1 %\n")
    v = json.loads(s.read_text())["verdict"]
    assert v["match"] is False and v["host_kept_up"] is True
    # the same mismatch on a host whose median tick lateness adds 70 ms at time scale 20
    r = _verdict(c, s, "0.01", "20", _stats_dir(tmp_path, 3.5, 0))
    assert r.returncode == 4, r.stderr
    assert r.stdout.startswith("the host did not keep up at time scale 20: median tick "
                               "lateness 3.50 ms wall"), r.stdout
    assert "--time-scale 11.4 would hold" in r.stdout


def test_verdict_unreadable_input_exit_2(verdict_inputs, tmp_path):
    c, s = verdict_inputs
    st = _stats_dir(tmp_path, 0.3, 0)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({"agents": {"1": {"phases": [{"start": 0}]}}}))
    for args in ((tmp_path / "missing.json", s, "0.05", "20", st),
                 (bad, s, "0.05", "20", st),
                 (keys, s, "0.05", "20", st),
                 (c, s, "five percent", "20", st),
                 (c, s, "0.05")):
        r = _verdict(*args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert r.stdout == "" and r.stderr.startswith("verdict: ")
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "verdict" not in json.loads(s.read_text())                 # nothing written


# ---------------------------------------------------------------- check_deps.sh


@pytest.mark.multiprocess
def test_check_deps_on_this_venv_offline():
    venv = Path(sys.prefix)
    r = _run([REPO / "deploy" / "check_deps.sh", "--venv", venv, "--",
              "tests/mascore/test_lock.py"], 180)
    out = r.stdout
    assert r.returncode == 0, out + r.stderr
    first = out.splitlines()[0]
    assert first.startswith("check_deps: checking the venv /"), out
    assert first.endswith(" as it is (nothing resolved or installed)"), out
    assert "resolving" not in out                         # nothing resolved, no registry
    lines = out.splitlines()
    head = lines.index("package                  locked        installed")
    assert re.fullmatch(r"\((\d+ moved|nothing moved: the lock is the installed set)\)",
                        next(ln for ln in lines[head + 1:] if ln.startswith("(")))
    assert "check_deps: the tests given (tests/mascore/test_lock.py) in the venv" in out
    assert re.search(r"^\d+ passed in ", out, re.M)
    assert lines[-1] == "check_deps: the project works with the releases installed in --venv"
    assert (venv / "bin" / "python").exists()             # the venv is left as it is


@pytest.mark.multiprocess
def test_check_deps_failing_tests_exit_1_and_no_venv_exit_2(tmp_path):
    r = _run([REPO / "deploy" / "check_deps.sh", "--venv", sys.prefix, "--",
              "tests/mascore/test_lock.py", "-k", "no_such_test"], 180)
    assert r.returncode == 1, r.stdout + r.stderr
    assert r.stdout.splitlines()[-1] == ("check_deps: the project does NOT work with the releases "
                                         "installed in --venv (fast tests exit 5, viewer tests "
                                         "exit 0)")
    r = _run([REPO / "deploy" / "check_deps.sh", "--venv", tmp_path], 60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == f"check_deps.sh: --venv {tmp_path}: no venv there (no bin/python)\n"
    r = _run([REPO / "deploy" / "check_deps.sh", "--no-such-option"], 60)
    assert r.returncode == 2 and "unknown option --no-such-option" in r.stderr


# ---------------------------------------------------------------- lock.sh


def _stub_wheels(where: Path) -> dict[str, str]:
    """Metadata-only wheels (METADATA as installed, Requires-Dist and all) of every
    distribution of this venv, and of the lock's pins this platform does not install
    (colorama on Windows): what a resolution reads.  ``{name: version}``."""
    dists = {}
    for d in metadata.distributions():
        name = canonical(d.metadata["Name"])
        if name not in ("mas-delay", "pip"):
            dists[name] = (d.version, d.read_text("METADATA"))
    for name, pin in read_lock(LOCK).items():
        dists.setdefault(name, (pin.version, f"Metadata-Version: 2.1\nName: {name}\n"
                                             f"Version: {pin.version}\n"))
    where.mkdir()
    for name, (version, meta) in dists.items():
        stem = f"{re.sub(r'[-_.]+', '_', name)}-{version}"
        with zipfile.ZipFile(where / f"{stem}-py3-none-any.whl", "w") as z:
            z.writestr(f"{stem}.dist-info/METADATA", meta)
            z.writestr(f"{stem}.dist-info/WHEEL", "Wheel-Version: 1.0\nGenerator: stub\n"
                                                   "Root-Is-Purelib: true\nTag: py3-none-any\n")
            z.writestr(f"{stem}.dist-info/RECORD", "")
    return {n: v for n, (v, _) in dists.items()}


def _pins(text: str) -> list[str]:
    """The ``name==version [; marker]`` lines of a lock, hashes and comments left out."""
    return [ln.rstrip(" \\") for ln in text.splitlines() if re.match(r"^[A-Za-z0-9]", ln)]


@pytest.mark.multiprocess
def test_lock_resolves_offline_into_a_file_of_its_own(tmp_path):
    before = LOCK.read_bytes()
    versions = _stub_wheels(tmp_path / "wheels")
    out = tmp_path / "relock.txt"
    r = _run([REPO / "deploy" / "lock.sh", "-o", out, "--offline", "--no-index",
              "--find-links", tmp_path / "wheels"], 300,
             env=_env(UV_CACHE_DIR=str(tmp_path / "uv-cache"), UV_NO_CONFIG="1"))
    if not (REPO / ".venv-tools" / "bin" / "uv").exists():
        pytest.skip(f"the pinned uv could not be installed (no registry?): {r.stderr[-500:]}")
    assert r.returncode == 0, r.stdout + r.stderr
    assert LOCK.read_bytes() == before                    # -o: the lock untouched
    text = out.read_text()
    pins = _pins(text)
    # the resolution gives back the committed lock's pins, markers included ...
    assert pins == _pins(before.decode()), sorted(set(pins) ^ set(_pins(before.decode())))
    # ... each pinned at the one version offered, with its hash, and says where it came from
    for p in pins:
        name, version = re.match(r"([^=]+)==(\S+)", p).groups()
        assert versions[canonical(name)] == version, p
    assert text.count("\n    --hash=sha256:") == len(pins)
    assert "    #   mas-delay (pyproject.toml)\n" in text and "deploy/lock.in" in text


def test_lock_option_errors_exit_2_before_resolving(tmp_path):
    """Options are read before uv is installed: this needs neither uv nor a registry."""
    r = _run([REPO / "deploy" / "lock.sh", "-o"], 60)
    assert r.returncode == 2 and r.stderr == "lock.sh: -o needs a file\n"
