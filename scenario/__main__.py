"""``python -m scenario``: the format's schema, its field reference, and a file check.

    python -m scenario schema [-o FILE]     the JSON Schema (scenario/mas-scenario.schema.json)
    python -m scenario reference            the field reference of docs/scenario.md
    python -m scenario check FILE...        parse each scenario file: "ok" or the error

Exit codes: 0 ok, 2 a file is refused (one line naming the field).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mascore.errors import ConfigError
from mascore.version import subcommand_epilogs, version_action


def main(cmd: str, files: list[Path], output: Path | None = None) -> int:
    """Run one command; returns the exit code."""
    from scenario import schema

    if cmd == "schema":
        text = schema.json_text()
        if output is None:
            sys.stdout.write(text)
        else:
            output.write_text(text)
        return 0
    if cmd == "reference":
        sys.stdout.write(schema.reference())
        return 0
    from scenario import load_scenario

    code = 0
    for f in files:
        try:
            scn = load_scenario(f)
        except ConfigError as exc:
            print(f"{f}: {exc}", file=sys.stderr)
            code = 2
        else:
            print(f"{f}: ok ({scn.name}, {scn.N} followers, {len(scn.links)} links)")
    return code


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m scenario", description="The scenario format: its JSON Schema, its "
        "field reference, and a check of scenario files.",
        epilog="example:\n  python -m scenario check deploy/scenarios/paper_a.toml\n\n"
               "exit codes: 0 ok; 2 a file is refused (one line naming the field)",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action=version_action("scenario"))
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("schema", help="print (or write) the JSON Schema of a scenario file")
    s.add_argument("-o", "--output", type=Path, help="write it to this file")
    sub.add_parser("reference", help="print the field reference (markdown)")
    c = sub.add_parser("check", help="parse scenario files; exit 2 if one is refused")
    c.add_argument("files", nargs="+", type=Path, metavar="FILE", help="scenario TOML files")
    subcommand_epilogs(sub, {
        "schema": "python -m scenario schema -o scenario/mas-scenario.schema.json",
        "reference": "python -m scenario reference > reference.md",
        "check": "python -m scenario check deploy/scenarios/*.toml"},
        "exit codes: 0 ok; 2 a file is refused (one line naming the field)")
    return ap


def cli(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    return main(a.cmd, getattr(a, "files", []), getattr(a, "output", None))


if __name__ == "__main__":
    sys.exit(cli())
