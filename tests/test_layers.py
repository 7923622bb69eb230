"""The import layering of the packages (README, "Architecture"), enforced.

Every import statement counts, the lazy ones inside functions included:

- ``mascore`` (shared plumbing) imports none of the others;
- ``scenario`` (the run description) imports only ``mascore``;
- ``design`` (the mathematics) and ``netem`` (delays at run time) import ``scenario`` and
  ``mascore``, never each other, and nothing of ``agentd``;
- no module takes part in an import cycle.

There is no exception: a rule that allowed part of a package would let the layers blur.
"""

from __future__ import annotations

import grimp
import pytest

PACKAGES = ("mascore", "scenario", "design", "netem", "agentd")


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph(*PACKAGES, cache_dir=None)


def _imports(graph, package: str) -> dict[str, set[str]]:
    out = {}
    for m in graph.find_children(package) | {package}:
        out[m] = graph.find_modules_directly_imported_by(m)
    for m in list(out):
        for child in graph.find_descendants(m):
            out.setdefault(child, graph.find_modules_directly_imported_by(child))
    return out


def _top(module: str) -> str:
    return module.split(".")[0]


@pytest.mark.parametrize("package, forbidden", [
    ("mascore", {"scenario", "design", "netem", "agentd"}),
    ("scenario", {"design", "netem", "agentd"}),
    ("netem", {"design", "agentd"}),
    ("design", {"netem", "agentd"}),
])
def test_no_upward_or_sideways_import(graph, package, forbidden):
    bad = sorted((m, d) for m, deps in _imports(graph, package).items() for d in deps
                 if _top(d) in forbidden)
    assert not bad, f"{package} imports what it may not: {bad}"


def test_the_rules_see_every_package(graph):
    # A package the graph did not find would make its rule vacuous.
    for p in PACKAGES:
        assert graph.find_children(p), p
    assert "scenario" in {_top(d) for deps in _imports(graph, "design").values() for d in deps}
    assert "scenario" in {_top(d) for deps in _imports(graph, "netem").values() for d in deps}


def test_no_import_cycles(graph):
    mods = set()
    for p in PACKAGES:
        mods |= graph.find_descendants(p) | {p}
    edges = {m: {d for d in graph.find_modules_directly_imported_by(m) if d in mods}
             for m in mods}
    # Tarjan's strongly connected components.
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges[v]:
                cycles.append(sorted(comp))

    for v in sorted(mods):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_checker_sees_lazy_imports(graph):
    # agentd.viewer imports the scenario parser inside main(): a graph that missed
    # function-level imports would make the tests above vacuous.
    assert "scenario" in graph.find_modules_directly_imported_by("agentd.viewer")


#: The one module that may import ``zenoh``: the transport seam.
ZENOH_MAY_IMPORT = {"mascore.bus"}


@pytest.fixture(scope="module")
def graph_with_zenoh():
    return grimp.build_graph(*PACKAGES, cache_dir=None, include_external_packages=True)


def test_only_the_bus_imports_zenoh(graph_with_zenoh):
    importers = graph_with_zenoh.find_modules_that_directly_import("zenoh")
    assert "mascore.bus" in importers          # the checker sees external (and lazy) imports
    bad = sorted(importers - ZENOH_MAY_IMPORT)
    assert not bad, f"only mascore.bus may import zenoh (use mascore.bus.Bus): {bad}"
