"""Reading a configuration document: one place for "cannot read" and "not valid ...".

Scenario files (TOML), gains and summaries (JSON) are read by several
commands; each bad file must give one line naming the file and what is wrong,
raised as the caller's :class:`mascore.errors.ConfigError` subclass (exit 2).
"""

from __future__ import annotations

import json
import pathlib
import tomllib
from typing import Any

from mascore.errors import ConfigError

__all__ = ["read_document"]


def read_document(path: str | pathlib.Path, fmt: str, what: str,
                  error: type[ConfigError] = ConfigError) -> Any:
    """The parsed content of a JSON or TOML file.

    Parameters
    ----------
    path : str or Path
    fmt : {"json", "toml"}
    what : str
        What the file is, for the message (``"scenario"``, ``"gains file"``).
    error : type
        The :class:`ConfigError` subclass to raise.

    Raises
    ------
    error
        ``<path>: cannot read <what> (<reason>)``, ``<path>: not valid UTF-8
        text (byte <n>)`` or ``<path>: not valid JSON
        (<msg> at line <n>)`` / ``<path>: not valid TOML (<reason>)``.
    """
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not valid UTF-8 text (byte {exc.start})") from None
    if fmt == "json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise error(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if fmt == "toml":
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise error(f"{p}: not valid TOML ({exc})") from None
    raise ValueError(f"fmt: must be json or toml, got {fmt!r}")
