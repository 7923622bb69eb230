"""Deriving a scenario from another by field path: the one supported way.

A path names fields of the scenario file, as the error messages do, with selectors for
the elements of a list::

    design.tau_bar                       a key
    runtime.supervision.watchdog         a key of a nested table (created if absent)
    links[3].profile.amp                 the 4th [[links]] table
    links[*].profile.offset              every link
    links[kind=act].profile.offset       every link whose kind is "act"
    links[kind=obs,dst=4].loss           several conditions
    links[obs/2/4].jitter                the link named obs/2/4 (kind/src/dst)
    faults[0].stop                       the first fault

:func:`replace` sets the value at every element the path selects, in a copy of the
scenario's document (the mapping it was parsed from), and parses the copy as a file is
parsed: a derived scenario is validated like a loaded one, with the same one-line
errors.  A path whose key the format does not have (:mod:`scenario.schema`), or whose
selector matches nothing, is refused with a :class:`~mascore.errors.ScenarioError`
naming it.  ``None`` as the value removes the key (the field's default applies).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from mascore import validators as val
from mascore.errors import ScenarioError
from scenario import schema as S
from scenario.records import Scenario

__all__ = ["replace", "derive_document", "parse_path"]

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\]]*\])*)")
_SELECTOR = re.compile(r"\[([^\]]*)\]")
_LINK_NAME = re.compile(r"(obs|act)/(\d+)/(\d+)")


def parse_path(path: str) -> list[tuple[str, list[str]]]:
    """``links[kind=act].profile.offset`` -> ``[("links", ["kind=act"]), ("profile", []), ...]``."""
    if not isinstance(path, str) or not path:
        raise ScenarioError(f"{val.shown(path)}: a field path must be a non-empty string")
    out = []
    for part in path.split("."):
        m = _SEGMENT.fullmatch(part)
        if not m:
            raise ScenarioError(f"{path}: {part!r} is not a key with optional [selectors]")
        out.append((m.group(1), _SELECTOR.findall(m.group(2))))
    return out


def _plain(v: Any) -> Any:
    """A value as TOML would give it (arrays and tuples as lists, numpy scalars as Python)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, np.generic):
        return v.item()
    return v


def _matches(item: Any, selector: str) -> bool:
    m = _LINK_NAME.fullmatch(selector)
    if m:
        return (isinstance(item, Mapping) and item.get("kind") == m.group(1)
                and item.get("src") == int(m.group(2)) and item.get("dst") == int(m.group(3)))
    for cond in selector.split(","):
        key, _, want = cond.partition("=")
        got = item.get(key.strip()) if isinstance(item, Mapping) else None
        if str(got) != want.strip():
            return False
    return True


def _select(items: list, selectors: list[str], where: str, path: str) -> list[tuple[int, Any]]:
    chosen = list(enumerate(items))
    for sel in selectors:
        if sel == "*":
            continue
        if re.fullmatch(r"-?\d+", sel):
            k = int(sel)
            if not -len(items) <= k < len(items):
                raise ScenarioError(f"{path}: {where} has {len(items)} elements, no [{k}]")
            chosen = [c for c in chosen if c[0] == k % len(items)]
        elif "=" in sel or _LINK_NAME.fullmatch(sel):
            chosen = [c for c in chosen if _matches(c[1], sel)]
        else:
            raise ScenarioError(f"{path}: [{sel}] is not a selector ([3], [*], [key=value] "
                                "or a link name such as [obs/2/4])")
    if not chosen:
        raise ScenarioError(f"{path}: {where}[{']['.join(selectors)}] matches no element")
    return chosen


def _child(node: S.Node | None, value: Any, key: str) -> S.Node | None:
    """The schema node of ``key`` inside ``node`` (a table, or a union's variant)."""
    if isinstance(node, S.Union):
        if isinstance(value, Mapping) and (node.tag in value or node.fallback):
            tag = value.get(node.tag, node.fallback)
            node = node.variants.get(tag)
        else:
            return None
    if isinstance(node, S.Table):
        return node.fields.get(key)
    return None


def _keys_of(node: S.Node | None, value: Any) -> list[str]:
    if isinstance(node, S.Union) and isinstance(value, Mapping):
        node = node.variants.get(value.get(node.tag, node.fallback))
    return list(node.fields) if isinstance(node, S.Table) else []


def _set(doc: Any, node: S.Node | None, steps: list, value: Any, where: str, path: str) -> None:
    (key, selectors), rest = steps[0], steps[1:]
    here = val.join(where, key)
    sub = _child(node, doc, key)
    if sub is None:
        have = ", ".join(_keys_of(node, doc))
        raise ScenarioError(f"{path}: {here} is not a field of the scenario"
                            + (f" ({where or 'the file'} has: {have})" if have else ""))
    if selectors:
        if not isinstance(sub, S.Array):
            raise ScenarioError(f"{path}: {here} is not a list; [{selectors[0]}] selects "
                                "elements of a list")
        items = doc.get(key)
        if not isinstance(items, list):
            raise ScenarioError(f"{path}: {here} is absent or not a list")
        targets = [(items, k, f"{here}[{k}]", sub.item)
                   for k, _ in _select(items, selectors, here, path)]
    elif rest and isinstance(sub, S.Array):
        raise ScenarioError(f"{path}: {here} is a list; select its elements with {key}[3], "
                            f"{key}[*] or {key}[key=value]")
    else:
        targets = [(doc, key, here, sub)]
    for holder, k, w, n in targets:
        if not rest:
            if value is None:
                if isinstance(holder, dict):
                    holder.pop(k, None)
                else:
                    raise ScenarioError(f"{path}: a list element cannot be removed")
            else:
                holder[k] = _plain(value)
            continue
        if isinstance(holder, dict) and k not in holder:
            if not isinstance(n, S.Table):
                raise ScenarioError(f"{path}: {w} is absent; set the whole of it first")
            holder[k] = {}
        child = holder[k]
        if not isinstance(child, Mapping):
            raise ScenarioError(f"{path}: {w} is not a table")
        if not isinstance(child, dict):
            child = holder[k] = dict(child)
        _set(child, n, rest, value, w, path)


def derive_document(doc: Mapping, changes: Mapping[str, Any]) -> dict:
    """A deep copy of a scenario document with each ``path: value`` of ``changes`` set.

    Only the paths are checked here (against :data:`scenario.schema.SCENARIO`); the values
    are checked when the document is parsed (:func:`replace` does both).
    """
    out = copy.deepcopy(dict(doc))
    for path, value in changes.items():
        _set(out, S.SCENARIO, parse_path(path), value, "", path)
    return out


def replace(scn: Scenario, path: str | Mapping[str, Any], value: Any = None) -> Scenario:
    """``scn`` with the field at ``path`` set to ``value``, validated as a loaded file is.

    Parameters
    ----------
    scn : Scenario
        A parsed scenario (it keeps the document it was parsed from).
    path : str or mapping
        A field path (module docstring), or a mapping of several paths to their values,
        set in order.
    value : object
        The new value, as it would be written in TOML (numbers, strings, lists, tables);
        ``None`` removes the key.

    Returns
    -------
    Scenario
        The derived scenario: no ``source`` (it is no file's content; write it with
        :func:`scenario.toml.dumps`), trace files resolved from ``scn``'s directory, and
        its document holding the change.

    Raises
    ------
    ScenarioError
        A path the format does not have, a selector that matches nothing, or a value the
        parser refuses (one line naming the field).
    """
    from scenario.parse import parse_scenario

    if scn.document is None:
        raise ScenarioError(f"scenario {scn.name!r} was not parsed from a document; "
                            "derive from one that was (load_scenario, parse_scenario)")
    changes = dict(path) if isinstance(path, Mapping) else {path: value}
    doc = derive_document(scn.document, changes)
    return parse_scenario(doc, base_dir=scn.base_dir)
