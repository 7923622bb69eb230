"""The project's exception hierarchy.

It lives in ``mascore``, the bottom of the import graph (``design``, ``netem``
and ``agentd`` all import it, it imports none of them), so that every package
raises from one family.  Every error subclasses a builtin, as
python-control's ``exception.py`` does, so callers that only know the builtin
still catch it.

Exit codes used by every command line: 0 ok, 2 bad input (:class:`ConfigError`
and subclasses), 3 infeasible design (``design.exceptions.InfeasibleError``).
"""

from __future__ import annotations


class MasError(Exception):
    """Base of every error raised on purpose by this project."""

    exit_code = 1


class ConfigError(MasError, ValueError):
    """A scenario, gains or command-line input is invalid.

    The message is one line and names the offending field, e.g.
    ``followers[2].A: expected 4x4, got 4x3``.
    """

    exit_code = 2


class ScenarioError(ConfigError):
    """The scenario file is invalid (exit 2); the message names the field by its path."""


class WireError(MasError, ValueError):
    """A network message failed validation.  ``reason`` is the counter name."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
