"""The command-line tools agree: one name for one meaning, every option explained, every
``--help`` with an example and the exit codes, ``--version`` on every tool.

The parsers are built in-process (no tool is run), so this covers every subcommand of
``design``, ``agentd``, ``netem`` and ``python -m scenario``.
"""

from __future__ import annotations

import argparse
import re

import pytest

from agentd.cli import build_parser as agentd_parser
from design.cli import _parser as design_parser
from netem.cli import _build_parser as netem_parser
from scenario.__main__ import build_parser as scenario_parser


TOOLS = {"design": design_parser, "agentd": agentd_parser, "netem": netem_parser,
         "scenario": scenario_parser}


def _commands():
    out = []
    for tool, make in TOOLS.items():
        p = make()
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        out.append((tool, "", p))
        for name, sp in (subs[0].choices.items() if subs else ()):
            out.append((tool, name, sp))
    return out


COMMANDS = _commands()
IDS = [f"{t} {c}".strip() for t, c, _ in COMMANDS]


def _options(p):
    return [a for a in p._actions if not isinstance(a, (argparse._HelpAction,
                                                         argparse._SubParsersAction))
            and a.help != argparse.SUPPRESS]


@pytest.mark.parametrize("tool, cmd, p", COMMANDS, ids=IDS)
def test_every_help_has_an_example_and_the_exit_codes(tool, cmd, p):
    ep = p.epilog or ""
    assert re.search(r"^examples?:\n  \S", ep, re.M), f"{tool} {cmd}: no example"
    assert re.search(r"^exit codes: 0 ", ep, re.M), f"{tool} {cmd}: no exit codes"


@pytest.mark.parametrize("tool, cmd, p", COMMANDS, ids=IDS)
def test_every_option_and_argument_is_explained_without_developer_notes(tool, cmd, p):
    for a in _options(p):
        name = "/".join(a.option_strings) or a.dest
        assert a.help, f"{tool} {cmd}: {name} has no help"
        assert "``" not in a.help, f"{tool} {cmd}: {name}: RST in the help"
    for text in (p.description or "", p.epilog or ""):
        assert "``" not in text and "argparse" not in text, f"{tool} {cmd}: developer notes"


def test_every_tool_has_version():
    for tool, make in TOOLS.items():
        assert any(a.option_strings == ["--version"] for a in make()._actions), tool


#: Options that several tools share, and what each help must say of them.
SHARED = {
    "--duration": r"(scenario|wall) seconds|runtime\.duration, scenario seconds",
    "--time-scale": r"scenario seconds per wall|time scale|>= 1",
    "--run-id": r"run's id|run id",
    "--tls-dir": r"certificates|where the files go",
}


def test_a_shared_option_says_what_it_means_everywhere():
    seen: dict[str, list[str]] = {}
    for tool, cmd, p in COMMANDS:
        for a in _options(p):
            for o in a.option_strings:
                seen.setdefault(o, []).append(f"{tool} {cmd}".strip())
                if o in SHARED:
                    assert re.search(SHARED[o], a.help or "", re.I), (tool, cmd, o, a.help)
    for o in SHARED:
        assert len(seen.get(o, [])) >= 2, (o, seen.get(o))
    # one meaning per name: --mode is Zenoh's client or peer mode only (the viewer's kind
    # is --viewer, as in run_cluster.sh and agentd launch)
    for tool, cmd, p in COMMANDS:
        for a in _options(p):
            if "--mode" in a.option_strings:
                assert set(a.choices) == {"client", "peer"}, (tool, cmd)
            if "--viewer" in a.option_strings:
                assert set(a.choices or ("native", "web", "none")) == {"native", "web", "none"}


#: Where a command's main output goes: -o/--output FILE (one file), --out DIR (a directory
#: of outputs) or --run-dir DIR (a run's directory). Other outputs are named for what they
#: hold (--save the recording, --summary, --stats, --json, --trace).
OUTPUT_NAMES = {"-o", "--output", "--out", "--run-dir", "--save", "--summary", "--stats",
                "--json", "--trace", "--rerun-save", "--events", "--status", "--doc"}


def test_outputs_are_named_by_one_rule():
    odd = re.compile(r"^--(out|output|dest|target)[-_]?\w*$|^--\w*-(out|output|dir)$")
    for tool, cmd, p in COMMANDS:
        for a in _options(p):
            for o in a.option_strings:
                if odd.match(o) and o not in OUTPUT_NAMES and o not in (
                        "--tls-dir", "--netns-plan", "--epoch-file", "--faults-executed",
                        "--checkpoint-dir"):
                    raise AssertionError(f"{tool} {cmd}: {o} is not a name of the rule")
            if "--output" in a.option_strings:
                assert "-o" in a.option_strings, (tool, cmd)
