"""``--version`` of the project's commands: the package's version and the versions that matter
for a run (Python, Zenoh, Rerun), from the installed distributions' metadata."""

from __future__ import annotations

import platform
from importlib import metadata

__all__ = ["version_line", "version_action"]


def _v(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def version_line(prog: str) -> str:
    """e.g. ``agentd 0.1.0 (mas-delay; Python 3.11.7, eclipse-zenoh 1.5.0, rerun-sdk 0.24.1)``."""
    return (f"{prog} {_v('mas-delay')} (mas-delay; Python {platform.python_version()}, "
            f"eclipse-zenoh {_v('eclipse-zenoh')}, rerun-sdk {_v('rerun-sdk')})")


def version_action(prog: str):
    """An argparse action class for ``--version``: prints :func:`version_line` unwrapped."""
    import argparse
    import sys

    class _Version(argparse.Action):
        def __init__(self, option_strings, dest=argparse.SUPPRESS, **kw):
            super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                             help="print the version (and Python's, Zenoh's and Rerun's) and exit")

        def __call__(self, parser, namespace, values, option_string=None):
            print(version_line(prog), file=sys.stdout, flush=True)
            parser.exit(0)

    return _Version


def subcommand_epilogs(sub, examples: dict[str, str], exits: str) -> None:
    """Every subcommand of ``sub`` (argparse subparsers) ends its ``--help`` with its
    example and the tool's exit codes (``tests/test_cli_options.py`` checks it)."""
    import argparse

    for name, sp in sub.choices.items():
        sp.formatter_class = argparse.RawDescriptionHelpFormatter
        if not sp.epilog:
            sp.epilog = f"example:\n  {examples[name]}\n\n{exits}"
