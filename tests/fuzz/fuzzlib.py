"""Shared strategies of the fuzz tests: mutations of valid documents."""

from __future__ import annotations

import copy
import math

from hypothesis import strategies as st

#: Values of every type a parsed document can hold, hostile ones included.
scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324]),
    st.text(max_size=12), st.binary(max_size=12),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12,
)
deep = st.integers(min_value=20, max_value=200).map(lambda d: _nest(d))


def _nest(depth: int):
    v: object = 1.0
    for _ in range(depth):
        v = [v]
    return v


def paths(doc, prefix=()):
    """Every (path, value) of a nested dict/list document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for k, v in enumerate(doc):
            yield from paths(v, prefix + (k,))


def set_at(doc, path, value):
    out = copy.deepcopy(doc)
    if not path:
        return value
    node = out
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return out


def delete_at(doc, path):
    out = copy.deepcopy(doc)
    if not path:
        return out
    node = out
    for p in path[:-1]:
        node = node[p]
    del node[path[-1]]
    return out


@st.composite
def mutated(draw, doc, rounds: int = 3):
    """``doc`` with 1..rounds mutations: a value replaced (any type, NaN/inf, deeply
    nested), a key deleted, an unknown key added, or a list resized (up to twice its
    length plus two).  Huge inputs are cheap to write directly, and each fuzz module
    has its own test of them."""
    out = doc
    for _ in range(draw(st.integers(1, rounds))):
        ps = list(paths(out))
        path, node = ps[draw(st.integers(0, len(ps) - 1))]
        op = draw(st.sampled_from(["replace", "replace", "delete", "add", "resize", "deep"]))
        if op == "replace":
            out = set_at(out, path, draw(values))
        elif op == "deep":
            out = set_at(out, path, draw(deep))
        elif op == "delete" and path:
            out = delete_at(out, path)
        elif op == "add" and isinstance(node, dict):
            out = set_at(out, path + (draw(st.text(min_size=1, max_size=8)),), draw(values))
        elif op == "resize" and isinstance(node, list):
            n = draw(st.integers(0, 2 * len(node) + 2))
            filler = node[0] if node else draw(values)
            out = set_at(out, path, (node * (n // max(len(node), 1) + 1))[:n] or [filler] * n)
    return out


#: Inputs fed to each parser in this run (printed at the end by conftest.py).
COUNT: dict[str, int] = {}


def count(parser: str) -> None:
    COUNT[parser] = COUNT.get(parser, 0) + 1


def one_line(exc: BaseException) -> bool:
    msg = str(exc)
    return bool(msg) and "\n" not in msg and len(msg) < 2000
