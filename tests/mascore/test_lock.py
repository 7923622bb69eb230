"""deploy/requirements.lock against pyproject.toml and the installed environment."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement

from mascore.envcheck import canonical, mismatches, read_lock, warn_if_untested

ROOT = Path(__file__).resolve().parents[2]
LOCK = ROOT / "deploy" / "requirements.lock"


def declared() -> list[Requirement]:
    p = tomllib.loads((ROOT / "pyproject.toml").read_text())
    reqs = (p["project"]["dependencies"] + p["project"]["optional-dependencies"]["test"]
            + p["build-system"]["requires"])
    return [Requirement(r) for r in reqs]


def test_every_declared_dependency_is_locked_within_its_range():
    pins = read_lock(LOCK)
    for req in declared():
        pin = pins.get(canonical(req.name))
        assert pin is not None, f"{req.name} is declared in pyproject.toml but not in the lock"
        assert req.specifier.contains(pin.version, prereleases=True), (
            f"{req.name}=={pin.version} in the lock is outside pyproject.toml's {req.specifier}")


def test_rerun_has_a_minor_upper_bound():
    (rerun,) = [r for r in declared() if canonical(r.name) == "rerun-sdk"]
    uppers = [s for s in rerun.specifier if s.operator == "<"]
    assert uppers, "rerun-sdk changes its API in every minor release: bound it"
    assert uppers[0].version.count(".") == 1 and uppers[0].version.startswith("0."), uppers


def _closure() -> set[str]:
    """Every distribution the project needs here, transitively (markers evaluated)."""
    env = default_environment()
    todo = [(r, "") for r in declared()]
    seen: set[str] = set()
    while todo:
        req, extra = todo.pop()
        if req.marker is not None and not req.marker.evaluate({**env, "extra": extra}):
            continue
        name = canonical(req.name)
        if name in seen:
            continue
        seen.add(name)
        for sub in metadata.requires(req.name) or []:
            todo.append((Requirement(sub), ""))
        for ex in req.extras:
            for sub in metadata.requires(req.name) or []:
                todo.append((Requirement(sub), ex))
    return seen


def test_the_lock_holds_every_transitive_dependency():
    pins = read_lock(LOCK)
    missing = sorted(_closure() - set(pins))
    assert not missing, f"needed but not in the lock: {missing} (run deploy/lock.sh)"


def test_every_pin_carries_hashes():
    text = LOCK.read_text()
    blocks = [b for b in text.split("\n") if b and not b.startswith((" ", "#"))]
    assert len(blocks) == len(read_lock(LOCK)) > 20
    for line in blocks:
        assert line.rstrip().endswith("\\"), f"no --hash after {line!r}"


def test_this_environment_is_the_locked_one():
    assert mismatches(LOCK) == []


def test_a_changed_version_is_named_in_one_line(tmp_path, capsys):
    have = metadata.version("msgpack")
    lock = tmp_path / "requirements.lock"
    lock.write_text(LOCK.read_text().replace(f"msgpack=={have} ", "msgpack==0.0.1 "))
    assert mismatches(lock) == [f"msgpack {have} is installed, the lock pins 0.0.1"]
    assert warn_if_untested({"msgpack"}, lock) is True
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "msgpack" in err[0] and have in err[0] and "0.0.1" in err[0]
    assert warn_if_untested({"numpy"}, lock) is False


def test_the_command_exits_1_on_a_mismatch_and_2_without_a_lock(tmp_path):
    lock = tmp_path / "requirements.lock"
    lock.write_text("numpy==0.0.1 \\\n    --hash=sha256:00\n")
    r = subprocess.run([sys.executable, "-m", "mascore.envcheck", str(lock)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "numpy" in r.stderr
    r = subprocess.run([sys.executable, "-m", "mascore.envcheck", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no such lock file" in r.stderr
