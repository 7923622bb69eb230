"""The import layering of the packages (README, "Architecture"), enforced.

Every import statement counts, the lazy ones inside functions included:

- ``mascore`` (shared plumbing) imports none of the other three;
- ``netem`` (delays) imports nothing of ``design`` or ``agentd``;
- ``design`` (the mathematics) imports of ``netem`` only the pure delay
  description (``netem.profiles``, ``netem.links``, ``netem.faults``) that a scenario's links
  are written in, and nothing of ``agentd``;
- no module takes part in an import cycle.
"""

from __future__ import annotations

import grimp
import pytest

PACKAGES = ("mascore", "design", "netem", "agentd")
#: What design may take from netem: the delay profiles and link specs, pure and I/O-free.
DESIGN_MAY_USE = {"netem", "netem.profiles", "netem.links", "netem.faults"}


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
    ("mascore", {"design", "netem", "agentd"}),
    ("netem", {"design", "agentd"}),
    ("design", {"agentd"}),
])
def test_no_upward_import(graph, package, forbidden):
    bad = sorted((m, d) for m, deps in _imports(graph, package).items() for d in deps
                 if _top(d) in forbidden)
    assert not bad, f"{package} imports upwards: {bad}"


def test_design_uses_only_the_pure_delay_description(graph):
    bad = sorted((m, d) for m, deps in _imports(graph, "design").items() for d in deps
                 if _top(d) == "netem" and d not in DESIGN_MAY_USE)
    assert not bad, f"design imports netem beyond its delay description: {bad}"
    for m in DESIGN_MAY_USE - {"netem"}:
        deps = graph.find_modules_directly_imported_by(m)
        assert {_top(d) for d in deps} <= {"mascore", "netem"}, (m, deps)
        assert {d for d in deps if _top(d) == "netem"} <= DESIGN_MAY_USE, (m, deps)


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
    # agentd.viewer imports design.scenario inside main(): a graph that missed
    # function-level imports would make the tests above vacuous.
    assert "design.scenario" in graph.find_modules_directly_imported_by("agentd.viewer")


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
