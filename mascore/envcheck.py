"""Is the installed environment the one that was tested?

``deploy/requirements.lock`` pins every distribution the project was tested
with.  :func:`mismatches` compares it with what is installed in the running
interpreter, and ``python -m mascore.envcheck [LOCK]`` prints one line per
difference (``rerun-sdk 0.47.0 is installed, the lock pins 0.46.1``) and
exits 1 when there is any.  ``deploy/lib.sh`` runs it on every start; the
viewer checks rerun-sdk itself before it builds the blueprint, so a venv
changed by hand (``pip install -U``) is named in one line, not in a traceback
from deep inside Rerun.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

#: The lock of a source checkout (editable install); absent in a wheel install.
DEFAULT_LOCK = Path(__file__).resolve().parent.parent / "deploy" / "requirements.lock"

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?$")


def canonical(name: str) -> str:
    """PEP 503 normalised name: ``Jinja2`` and ``typing_extensions`` compare as
    ``jinja2`` and ``typing-extensions``."""
    return re.sub(r"[-_.]+", "-", name).lower()


@dataclass(frozen=True)
class Pin:
    name: str
    version: str
    marker: str | None = None

    def applies(self) -> bool:
        """Whether the pin's environment marker holds here (no marker: always)."""
        if not self.marker:
            return True
        from packaging.markers import Marker

        return Marker(self.marker).evaluate()


def read_lock(path: str | Path) -> dict[str, Pin]:
    """The ``name==version [; marker]`` lines of a pip/uv requirements lock."""
    pins: dict[str, Pin] = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        m = _PIN.match(line.strip())
        if m:
            name = canonical(m.group(1))
            pins[name] = Pin(name, m.group(2), m.group(3))
    return pins


def installed() -> dict[str, str]:
    """Installed distributions of this interpreter, by canonical name."""
    out: dict[str, str] = {}
    for d in metadata.distributions():
        name = d.metadata["Name"]
        if name:
            out.setdefault(canonical(name), d.version)
    return out


def mismatches(lock: str | Path = DEFAULT_LOCK, only: set[str] | None = None) -> list[str]:
    """One sentence per locked distribution that is missing or at another version.

    Parameters
    ----------
    lock : path
        The requirements lock.
    only : set of str, optional
        Check these distributions only (canonical names).
    """
    have = installed()
    out = []
    for name, pin in sorted(read_lock(lock).items()):
        if only is not None and name not in only:
            continue
        if not pin.applies():
            continue
        got = have.get(name)
        if got is None:
            out.append(f"{name} is not installed, the lock pins {pin.version}")
        elif got != pin.version:
            out.append(f"{name} {got} is installed, the lock pins {pin.version}")
    return out


def warn_if_untested(names: set[str], lock: str | Path = DEFAULT_LOCK, stream=None,
                     warn=None) -> bool:
    """Print one warning line per mismatch of ``names``; ``True`` when there was any.

    ``warn``: called with each warning's text instead (a node's WARN line,
    :class:`mascore.logfmt.NodeLog`). Silent (and ``False``) where there is no lock, as in a
    wheel install.
    """
    if not Path(lock).is_file():
        return False
    found = mismatches(lock, {canonical(n) for n in names})
    for line in found:
        text = f"untested environment: {line} (deploy/lock.sh, deploy/run_tests.sh)"
        if warn is not None:
            warn(text)
        else:
            print(f"warning: {text}", file=stream or sys.stderr, flush=True)
    return bool(found)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    lock = Path(args[0]) if args else DEFAULT_LOCK
    if not lock.is_file():
        print(f"envcheck: {lock}: no such lock file", file=sys.stderr)
        return 2
    found = mismatches(lock)
    for line in found:
        print(f"warning: untested environment: {line}", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
