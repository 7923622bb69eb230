"""Every repository path the README and the docs name exists (docs that cannot drift).

A path is a backquoted or linked ``agentd/...``, ``netem/...``, ``design/...``,
``mascore/...``, ``deploy/...``, ``bench/...``, ``tests/...`` or ``docs/...`` file name
(with an extension: Zenoh keys and Rerun entity paths look alike and are not files), with
an optional ``::test`` or ``:function`` suffix (the file must exist, and a named test or
function must be defined in it).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
TOP = ("agentd", "netem", "design", "mascore", "deploy", "bench", "tests", "docs")
EXT = r"\.(?:py|sh|md|toml|json|csv|lock|in|txt|png)"
PATH = re.compile(r"(?<![\w./<-])((?:%s)/[\w./-]*%s)(?:(::|:)(\w+))?" % ("|".join(TOP), EXT))


def _named(doc: Path):
    text = doc.read_text()
    for chunk in re.findall(r"`([^`\n]+)`|\]\(([^)\s]+)\)", text):
        for part in chunk:
            for m in PATH.finditer(part):
                yield m.group(1), m.group(3)


def _missing(doc: Path) -> list[str]:
    base = REPO if doc.parent == REPO else doc.parent
    bad = []
    for path, func in _named(doc):
        p = REPO / path
        if not p.exists() and not (base / path).exists():
            bad.append(path)
            continue
        if func and p.is_file() and p.suffix == ".py" and \
                not re.search(rf"^\s*(def|class) {func}\b", p.read_text(), re.M):
            bad.append(f"{path}::{func}")
    return sorted(set(bad))


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_named_path_exists(doc):
    bad = _missing(doc)
    assert not bad, f"{doc.name} names what does not exist: {bad}"


def test_the_check_finds_what_is_missing(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("`agentd/nope.py`, [x](agentd/cli.py), `agentd/cli.py::cli`, "
                   "`tests/test_docs_paths.py::no_such_test`, `netem/link/obs_1_2/target_delay`")
    assert _missing(doc) == ["agentd/nope.py", "tests/test_docs_paths.py::no_such_test"]
