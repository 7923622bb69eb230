"""Assumption checks: controllability, spanning tree, Assumption 6/4, observer condition."""

from __future__ import annotations

import numpy as np
import pytest

from design import checks as ck
from design.exceptions import AssumptionError

from design_paper import plant_1, plant_2, plant_3


@pytest.mark.parametrize("plant", [plant_1, plant_2, plant_3])
def test_paper_plants_controllable(plant):
    A, B = plant()
    r = ck.controllability(A, B, agent=7)
    assert r.ok and r.value == A.shape[0]


def test_uncontrollable_pair_named():
    A = np.diag([-1.0, 2.0, 0.0])
    B = np.array([[1.0], [0.0], [1.0]])      # the unstable mode 2.0 is not reachable
    r = ck.controllability(A, B, agent=5)
    assert not r.ok and r.value == 2
    assert "follower 5" in r.message and "not controllable" in r.message
    with pytest.raises(AssumptionError, match="follower 5"):
        ck.require(r)


def test_controllability_not_fooled_by_scale():
    # A badly scaled but controllable chain (powers of A grow like 1e3^k).
    A = np.diag([1e3, 1e3, 1e3], 1)
    B = np.array([[0], [0], [0], [1e-3]])
    assert ck.controllability(A, B).ok


def _adj(n, edges):
    a = np.zeros((n + 1, n + 1))
    for s, d in edges:
        a[d, s] = 1.0
    return a


def test_spanning_tree_paper_graph():
    a = _adj(4, [(0, 1), (1, 2), (3, 2), (2, 3), (2, 4), (4, 1)])
    assert ck.spanning_tree(a, (1, 2, 3, 4)).ok


def test_no_spanning_tree_names_unreachable():
    # 3 <-> 4 form an island the leader cannot reach.
    a = _adj(4, [(0, 1), (1, 2), (3, 4), (4, 3)])
    r = ck.spanning_tree(a, (1, 2, 3, 4))
    assert not r.ok and "3, 4" in r.message and "spanning tree" in r.message
    with pytest.raises(AssumptionError):
        ck.require(r)


def test_loader_also_refuses_no_spanning_tree(scenarios):
    import dataclasses

    from scenario import Edge, spanning_tree_unreached

    s = scenarios["a"]
    edges = tuple(e for e in s.edges if e.src != 0)   # drop the leader's only edge
    assert spanning_tree_unreached(s.ids, edges) == [1, 2, 3, 4]
    s2 = dataclasses.replace(s, edges=edges + (Edge(1, 2, 1.0),))
    assert not ck.spanning_tree(s2.adjacency(), s2.ids).ok


@pytest.mark.parametrize("A0,ok", [
    ([[0, 1], [0, -1]], True),        # (a): 0, -1
    ([[-1, 1], [0, -1]], True),       # (b): -1 double, Re < 0
    ([[0, 1], [0, 0]], False),        # (c): 0 double on the axis
    ([[0, 1], [-1, 0]], True),        # +-j simple
    ([[0.1, 0], [0, -1]], False),     # unstable
    ([[0, 0], [0, 0]], False),        # 0 double (semisimple but not simple)
])
def test_assumption6(A0, ok):
    r = ck.leader_eigenvalues(np.array(A0, float))
    assert r.ok is ok
    assert not r.fatal or r.ok   # a violation is a warning, never fatal
    if not ok:
        assert "Assumption 6 violated" in r.message


def test_assumption4_homogeneous():
    A, _ = plant_1()           # eigenvalues 0, 0, -2: fine for Assumption 4
    assert ck.leader_eigenvalues(A, homogeneous=True).ok
    assert not ck.leader_eigenvalues(np.diag([0.5, -1.0]), homogeneous=True).ok


def test_observer_condition(scenarios):
    s = scenarios["a"]
    r = ck.observer_condition(s.leader.A, s.L1(), 0.3)
    assert r.ok and r.value > 0 and "margin" in r.message
    # Brute force on the Kronecker matrix agrees with the eigenvalue-sum shortcut.
    N, n = s.N, s.leader.n
    big = np.kron(np.eye(N), s.leader.A) - np.kron(s.L1(), 0.3 * np.eye(n))
    assert -np.max(np.linalg.eigvals(big).real) == pytest.approx(r.value, abs=1e-9)
    # An unstable leader cannot be tracked by this observer with a weak coupling.
    bad = ck.observer_condition(np.array([[0.5, 0], [0, -1.0]]), s.L1(), 0.01)
    assert not bad.ok and bad.fatal and "fails" in bad.message


def test_loader_refuses_graph_without_spanning_tree(tmp_path):
    from design.exceptions import ScenarioError
    from scenario import load_scenario

    from design_paper import SCEN

    text = (SCEN / "paper_a.toml").read_text()
    edge = "  { src = 0, dst = 1, weight = 1.0 },\n"
    assert edge in text
    p = tmp_path / "no_tree.toml"
    p.write_text(text.replace(edge, ""))
    with pytest.raises(ScenarioError, match="spanning tree"):
        load_scenario(p)
