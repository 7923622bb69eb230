"""``design generate``: N followers of K paper plant types on a seeded random digraph."""

from __future__ import annotations

import numpy as np
import pytest

from design.cli import main
from design.generate import PLANT_TYPES, GenerateParams, generate, random_digraph, scenario_toml
from scenario import load_scenario, parse_scenario, spanning_tree_unreached
from scenario.records import Edge


def _write(tmp_path, params, name="gen.toml"):
    p = tmp_path / name
    p.write_text(scenario_toml(generate(params)))
    return p


def test_loads_with_the_paper_plants_links_and_sections(tmp_path):
    scn = load_scenario(_write(tmp_path, GenerateParams(followers=7, types=3, seed=5,
                                                        duration=60.0)))
    assert scn.N == 7 and scn.ids == tuple(range(1, 8))
    for f in scn.followers:
        _, A, B, C = PLANT_TYPES[(f.id - 1) % 3]
        assert np.array_equal(f.A, A) and np.array_equal(f.B, B) and np.array_equal(f.C, C)
        assert np.all(np.abs(f.x0) <= 0.8)
    assert len({f.plant_key for f in scn.followers}) == 3
    assert np.array_equal(scn.leader.A, [[0, 1], [0, -1]])
    assert len(scn.edges) == round(1.5 * 7)
    assert all(lk.semantics == "paper" for lk in scn.links)
    obs = [lk for lk in scn.links if lk.kind == "obs"]
    act = [lk for lk in scn.links if lk.kind == "act"]
    assert len(obs) == len(scn.edges) and len(act) == 7
    t = np.linspace(0, 60, 6001)
    for lk in obs:
        tau = np.array([lk.profile.tau(x) for x in t])
        assert 1.0 - 1e-9 <= tau.min() and tau.max() <= 11.0 + 1e-9
    for lk in act:
        tau = np.array([lk.profile.tau(x) for x in t])
        assert tau.min() >= 0.1 - 1e-9 and tau.max() <= 0.9 + 1e-9
    d, r = scn.design, scn.runtime
    assert (d.algorithm, d.tau_bar, d.tau_hat, d.delta, d.varepsilon) == (1, 0.9, 0.8, 0.1, 0.3)
    assert scn.observer.epsilon == 0.3
    assert (r.duration, r.tick_hz, r.publish_hz, r.phases) == (60.0, 200.0, 100.0,
                                                               (0.0, 15.0, 30.0, 60.0))


@pytest.mark.parametrize("n,degree", [(1, 1.0), (2, 1.0), (5, 1.0), (12, 1.5), (30, 3.0),
                                      (6, 6.0)])
def test_spanning_tree_rooted_at_the_leader_for_many_seeds(n, degree):
    for seed in range(200):
        edges = random_digraph(n, degree, np.random.default_rng(seed))
        assert len(edges) == len(set(edges)) == round(degree * n)
        assert all(s != d and d != 0 and 0 <= s <= n and 1 <= d <= n for s, d in edges)
        assert spanning_tree_unreached(tuple(range(1, n + 1)),
                                       tuple(Edge(s, d) for s, d in edges)) == []


def test_deterministic_by_seed_and_different_seeds_differ():
    a = scenario_toml(generate(GenerateParams(followers=10, seed=3)))
    assert a == scenario_toml(generate(GenerateParams(followers=10, seed=3)))
    b = scenario_toml(generate(GenerateParams(followers=10, seed=4)))
    assert a != b
    da, db = generate(GenerateParams(followers=10, seed=3)), generate(GenerateParams(followers=10,
                                                                                     seed=4))
    assert da["graph"] != db["graph"] and da["links"] != db["links"]
    assert [f["x0"] for f in da["followers"]] != [f["x0"] for f in db["followers"]]
    parse_scenario(da)
    parse_scenario(db)


def test_types_cycle(tmp_path):
    scn = load_scenario(_write(tmp_path, GenerateParams(followers=5, types=2, seed=1)))
    assert [f.n for f in scn.followers] == [3, 4, 3, 4, 3]
    scn = load_scenario(_write(tmp_path, GenerateParams(followers=3, types=1, seed=1)))
    assert [f.n for f in scn.followers] == [3, 3, 3]


@pytest.mark.parametrize("args,field", [
    (["--followers", "0"], "--followers"),
    (["--followers", "4", "--types", "4"], "--types"),
    (["--followers", "2", "--types", "3"], "--types"),
    (["--followers", "4", "--degree", "0.5"], "--degree"),
    (["--followers", "4", "--degree", "4.5"], "--degree"),
    (["--followers", "4", "--seed", "-1"], "--seed"),
    (["--followers", "4", "--duration", "0"], "--duration"),
    (["--followers", "4", "--publish-hz", "300"], "--publish-hz"),
    (["--followers", "4", "--tick-hz", "200", "--publish-hz", "70"], "--publish-hz"),
    (["--followers", "4", "--name", "a/b"], "--name"),
    (["--followers", "four"], "--followers"),
    (["--followers", "4", "--publication", "sideways"], "--publication"),
    (["--types", "2"], "--followers"),
])
def test_bad_options_one_line_exit_2(tmp_path, capsys, args, field):
    out = tmp_path / "x.toml"
    try:
        rc = main(["generate", *args, "-o", str(out)])
    except SystemExit as exc:  # argparse's own errors (a type, a missing option)
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("design: error:"), err
    assert field in err, err
    assert not out.exists()


def test_cli_writes_a_file_that_passes_check(tmp_path, capsys):
    out = tmp_path / "g.toml"
    assert main(["generate", "--followers", "6", "--types", "3", "--seed", "2", "--degree", "2",
                 "--duration", "60", "-o", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("# Generated by: design generate --followers 6 --types 3 --seed 2 "
                           "--degree 2 --duration 60")
    assert load_scenario(out).name == "gen-n6-k3-s2"
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    so = capsys.readouterr().out
    assert "all checks pass" in so and "WARN" not in so, so


def test_publication_is_written_only_when_staggered(tmp_path, capsys):
    out = tmp_path / "s.toml"
    assert main(["generate", "--followers", "4", "--seed", "2", "--publication", "staggered",
                 "-o", str(out)]) == 0
    text = out.read_text()
    assert "--publication staggered" in text.splitlines()[0]
    assert load_scenario(out).runtime.publication == "staggered"
    aligned = scenario_toml(generate(GenerateParams(followers=4, seed=2)))
    assert "publication" not in aligned
    assert load_scenario(_write(tmp_path, GenerateParams(followers=4, seed=2))
                         ).runtime.publication == "aligned"
    from mascore.errors import ConfigError

    with pytest.raises(ConfigError, match="--publication: must be aligned or staggered"):
        GenerateParams(followers=4, publication="x").check()


@pytest.mark.slow
def test_gains_for_8_followers_of_3_types_one_solve_per_type(tmp_path, capsys, monkeypatch):
    import design.lmi as lmi
    from design.gains import load_gains

    calls = []
    real = lmi.solve_lmi

    def counting(A, B, prm, opt=None, K=None, **kw):
        if K is None:
            calls.append(A.shape)
        return real(A, B, prm, opt, K=K, **kw)

    monkeypatch.setattr(lmi, "solve_lmi", counting)
    scen, out = tmp_path / "g.toml", tmp_path / "g.json"
    assert main(["generate", "--followers", "8", "--types", "3", "--seed", "11", "-o",
                 str(scen)]) == 0
    assert main(["gains", str(scen), "-o", str(out)]) == 0, capsys.readouterr().err
    assert sorted(calls) == [(3, 3), (4, 4), (6, 6)]
    g = load_gains(out, load_scenario(scen))
    assert [a.id for a in g.agents] == list(range(1, 9))
    assert g.all_certified and g.all_scenario_certified
