"""The [[links]] table: strict validation, seeds, queue sizing, round trip."""

from __future__ import annotations

import pathlib
import tomllib

import pytest

from mascore.errors import ConfigError
from scenario.links import (JitterSpec, LinkSpec, LossSpec, derive_seed, parse_link,
                            parse_links, update_link)

from scenario.profiles import Sinusoid
from scenario_cases import BAD_LINKS, BASE, with_

REPO = pathlib.Path(__file__).resolve().parents[2]
PAPER = REPO / "deploy" / "scenarios" / "paper_a.toml"


def _paper_links(**kw):
    data = tomllib.loads(PAPER.read_text())
    kw.setdefault("default_semantics", data.get("semantics", "network"))
    return parse_links(data["links"], base_dir=PAPER.parent, seed=data["seed"], **kw), data


def test_paper_scenario_links():
    links, data = _paper_links()
    assert len(links) == 10
    names = [l.name for l in links]
    assert names[:6] == ["obs/0/1", "obs/1/2", "obs/3/2", "obs/2/3", "obs/2/4", "obs/4/1"]
    assert names[6:] == ["act/1/1", "act/2/2", "act/3/3", "act/4/4"]
    l24 = links[4]
    assert l24.profile == Sinusoid(offset=6.0, amp=4.0, omega=2.0)
    assert l24.ordering == "exact"
    assert l24.jitter is None and l24.loss is None and l24.duplicate == 0.0
    # The paper's largest delay is 11 s (6 + 5 sin 0.1 t, link 4 -> 1).
    assert max(l.profile.bounds(400.0)[1] for l in links) == pytest.approx(11.0)
    # Seeds: derived, distinct per link, reproducible.
    assert len({l.seed for l in links}) == 10
    assert l24.seed == derive_seed(data["seed"], "obs/2/4")
    again, _ = _paper_links()
    assert [l.seed for l in again] == [l.seed for l in links]


def test_derive_seed_is_stable():
    """A fixed value: changing the derivation would silently change every run.
    Checked by breaking derive_seed to hash "{seed}/{name}" instead of "{seed}:{name}":
    it fails."""
    assert derive_seed(1, "obs/2/4") == 5683233892510717639
    assert derive_seed(20240601, "obs/0/1") == 7033270666919990333
    assert derive_seed(1, "obs/2/4") != derive_seed(2, "obs/2/4")
    assert 0 <= derive_seed(20240601, "obs/0/1") < 2**63
    import hashlib
    h = hashlib.sha256(b"7:act/1/1").digest()
    assert derive_seed(7, "act/1/1") == int.from_bytes(h[:8], "big") >> 1


def test_full_table_round_trip():
    tab = {
        "kind": "obs", "src": 2, "dst": 4,
        "profile": {"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0},
        "semantics": "network",
        "ordering": "fifo",
        "jitter": {"dist": "pareto", "scale": 0.001, "shape": 2.5, "cap": 0.05},
        "loss": {"model": "gilbert", "p_gb": 0.01, "p_bg": 0.3, "loss_good": 0.0,
                 "loss_bad": 0.8},
        "duplicate": 0.01, "seed": 42, "queue_limit": 5000,
    }
    spec = parse_link(tab)
    assert spec.jitter == JitterSpec("pareto", 0.001, 2.5, 0.05)
    assert spec.loss == LossSpec("gilbert", p_gb=0.01, p_bg=0.3, loss_good=0.0, loss_bad=0.8)
    assert spec.seed == 42 and spec.queue_limit == 5000 and spec.name == "obs/2/4"
    assert spec.to_table() == tab
    assert parse_link(spec.to_table()) == spec
    # Default-filled links round trip too.
    links, _ = _paper_links()
    for l in links:
        assert parse_link(l.to_table()) == l


def test_queue_limit_default_from_largest_delay():
    links, _ = _paper_links()
    l41 = links[5]
    assert l41.queue_limit is None
    # 2 x 100 Hz x 11 s = 2200 messages held at most.
    assert l41.resolved_queue_limit(100.0) == 2200
    assert l41.resolved_queue_limit(1000.0) == 22000
    act = links[6]  # 0.5 + 0.1 cos: small, so the floor applies
    assert act.resolved_queue_limit(100.0) == 1024
    assert act.replace(queue_limit=7).resolved_queue_limit(100.0) == 7


def test_loss_mean_rate():
    assert LossSpec("bernoulli", p=0.2).mean_rate == 0.2
    g = LossSpec("gilbert", p_gb=0.1, p_bg=0.3, loss_good=0.0, loss_bad=1.0)
    assert g.mean_rate == pytest.approx(0.25)


@pytest.mark.parametrize("tab, msg", BAD_LINKS)
def test_bad_tables_name_the_field(tab, msg):
    with pytest.raises(ConfigError, match=msg) as ei:
        parse_links([tab], base_dir=None, seed=1)
    assert "\n" not in str(ei.value)


def test_duplicate_links_refused():
    with pytest.raises(ConfigError, match=r"^links\[1\]: duplicate link obs/0/1 \(also links\[0\]\)"):
        parse_links([BASE, dict(BASE)], base_dir=None, seed=1)


def test_index_in_error_and_custom_where():
    tabs = [BASE, with_(dst=2), with_(dst=3, profile={"kind": "constant"})]
    with pytest.raises(ConfigError, match=r"^scn\.links\[2\]\.profile\.value: required$"):
        parse_links(tabs, base_dir=None, seed=1, where="scn.links")


def test_not_a_list():
    with pytest.raises(ConfigError, match=r"^links: must be an array"):
        parse_links({"kind": "obs"}, base_dir=None, seed=1)


def test_trace_profile_relative_to_base_dir(tmp_path):
    (tmp_path / "tr.csv").write_text("0,1\n10,2\n")
    (l,) = parse_links([with_(profile={"kind": "trace", "file": "tr.csv"})],
                       base_dir=tmp_path, seed=3)
    assert l.profile.tau(5.0) == pytest.approx(1.5)
    assert isinstance(l, LinkSpec)


def test_importing_netem_pulls_in_neither_zenoh_nor_rerun():
    import subprocess
    import sys

    code = ("import sys, scenario.links, scenario.profiles, netem.scheduler, netem.config, "
            "netem.impair, netem.proxy, netem.cli, netem.stress; "
            "print('zenoh' in sys.modules, 'rerun' in sys.modules, 'design' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60).stdout.split()
    assert out == ["False", "False", "False"]


def test_netem_links_command_prints_the_table():
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "netem.cli", "links", str(PAPER)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    tabs = json.loads(r.stdout)
    links, _ = _paper_links()
    assert tabs == [l.to_table() for l in links]


def test_semantics_default_and_what_a_paper_link_refuses():
    base = {"kind": "obs", "src": 0, "dst": 1, "profile": {"kind": "constant", "value": 1.0}}
    assert parse_link(base).semantics == "network"
    assert parse_link(base, default_semantics="paper").semantics == "paper"
    assert parse_link({**base, "semantics": "network"}, default_semantics="paper").semantics \
        == "network"
    for key, value in (("jitter", {"dist": "uniform", "scale": 0.001}), ("duplicate", 0.1),
                       ("ordering", "fifo")):
        with pytest.raises(ConfigError, match=rf"^links\[0\]\.{key}: applies to network "
                                              "semantics only"):
            parse_link({**base, key: value, "semantics": "paper"})
    with pytest.raises(ConfigError, match=r"^links\[0\]\.semantics: must be one of"):
        parse_link({**base, "semantics": "receive"})
    spec = parse_link({**base, "semantics": "paper"})
    with pytest.raises(ConfigError, match="cannot be changed on a running link"):
        update_link(spec, {"semantics": "network"})
