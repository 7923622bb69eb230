"""mascore.files.read_document: one line per bad file, in the caller's error type."""

from __future__ import annotations

import pytest

from mascore.errors import ConfigError
from mascore.files import read_document


class OwnError(ConfigError):
    pass


def test_reads_json_and_toml(tmp_path):
    (tmp_path / "a.json").write_text('{"x": [1, 2]}')
    (tmp_path / "a.toml").write_text('x = [1, 2]\n[t]\ny = "z"\n')
    assert read_document(tmp_path / "a.json", "json", "thing") == {"x": [1, 2]}
    assert read_document(tmp_path / "a.toml", "toml", "thing") == {"x": [1, 2], "t": {"y": "z"}}


@pytest.mark.parametrize("name, text, fmt, pattern", [
    ("missing.json", None, "json", r"missing\.json: cannot read gains file \(No such file"),
    ("bad.json", "{not json", "json", r"bad\.json: not valid JSON \(.* at line 1\)$"),
    ("bad.toml", "x = = 1", "toml", r"bad\.toml: not valid TOML \("),
])
def test_bad_files_raise_one_line_of_the_callers_type(tmp_path, name, text, fmt, pattern):
    p = tmp_path / name
    if text is not None:
        p.write_text(text)
    with pytest.raises(OwnError, match=pattern) as exc:
        read_document(p, fmt, "gains file", OwnError)
    assert "\n" not in str(exc.value)


def test_a_directory_is_a_read_error_not_a_crash(tmp_path):
    with pytest.raises(ConfigError, match="cannot read scenario"):
        read_document(tmp_path, "toml", "scenario")


def test_unknown_format_is_a_programming_error(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    with pytest.raises(ValueError, match="fmt: must be json or toml"):
        read_document(tmp_path / "a.json", "yaml", "thing")
