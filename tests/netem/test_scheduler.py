"""The release scheduler with an injected clock: exact times, ordering, loss, overflow."""

from __future__ import annotations

import math
import pathlib
import tomllib

import numpy as np
import pytest

from netem.impair import Impairment
from scenario.links import parse_link, parse_links
from scenario.profiles import Constant
from netem.scheduler import Release, Scheduler

NS = 1_000_000_000
REPO = pathlib.Path(__file__).resolve().parents[2]


def link(profile, **kw):
    tab = {"kind": "obs", "src": 2, "dst": 4, "profile": profile, "seed": 7,
           "queue_limit": 1_000_000}
    tab.update(kw)
    return parse_link(tab)


SIN24 = {"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0}


def run_virtual(sched, name, send_times_ns, step_ns=1_000_000):
    """Offer messages at their send times and collect releases on a 1 ms virtual clock."""
    out = []
    sends = list(send_times_ns)
    i = 0
    now = 0
    end = max(sends) + 20 * NS
    while now <= end:
        while i < len(sends) and sends[i] <= now:
            sched.offer(name, i, sends[i], now)
            i += 1
        out.extend(sched.due(now))
        now += step_ns
    return out


def test_exact_release_times():
    s = Scheduler([link(SIN24)])
    t_send = [0, 123_456_789, 2 * NS, 7 * NS + 5]
    for k, t in enumerate(t_send):
        (r,) = s.offer("obs/2/4", k, t, now_ns=t)
        want = t + int((6 + 4 * math.sin(2 * t * 1e-9)) * 1e9)
        assert r == Release(want, "obs/2/4", k)
    assert s.next_release_ns() == min(
        t + int((6 + 4 * math.sin(2 * t * 1e-9)) * 1e9) for t in t_send)
    assert s.due(0) == []
    # Everything comes out at its own target when the clock passes it.
    got = s.due(100 * NS)
    assert sorted(r.release_ns for r in got) == [r.release_ns for r in got]
    assert {r.payload for r in got} == {0, 1, 2, 3}
    assert s.next_release_ns() is None and len(s) == 0


def test_due_respects_now_exactly():
    s = Scheduler([link({"kind": "constant", "value": 0.5})])
    s.offer("obs/2/4", "a", 1 * NS, 1 * NS)
    assert s.due(1 * NS + NS // 2 - 1) == []
    assert s.due(1 * NS + NS // 2) == [Release(1 * NS + NS // 2, "obs/2/4", "a")]


def test_zero_delay_and_negative_profile_clip():
    s = Scheduler([link({"kind": "sin", "offset": -1.0, "amp": 0.5, "omega": 1.0})])
    (r,) = s.offer("obs/2/4", None, 5 * NS, 5 * NS)
    assert r.release_ns == 5 * NS


def test_reordering_on_fast_profile_exact():
    """6 + 4 sin 2t falls at up to 8 s/s: messages sent later are released earlier."""
    s = Scheduler([link(SIN24, ordering="exact")])
    sends = [k * 10_000_000 for k in range(2000)]  # 100 Hz for 20 s
    rel = run_virtual(s, "obs/2/4", sends)
    assert len(rel) == 2000
    order = [r.payload for r in rel]
    assert order != sorted(order)
    # Every message released at its own target (to the 1 ms virtual tick).
    for r in rel:
        t = sends[r.payload]
        assert r.release_ns == t + int((6 + 4 * math.sin(2 * t * 1e-9)) * 1e9)
    # The reorder counter equals the number of messages that overtake an earlier one.
    targets = [t + int((6 + 4 * math.sin(2 * t * 1e-9)) * 1e9) for t in sends]
    running, expect = -1, 0
    for x in targets:
        if x < running:
            expect += 1
        running = max(running, x)
    st = s.stats()["obs/2/4"]
    assert st["reordered"] == expect > 100
    assert st["in"] == st["out"] == 2000


def test_fifo_never_overtakes():
    s = Scheduler([link(SIN24, ordering="fifo")])
    sends = [k * 10_000_000 for k in range(2000)]
    rel = run_virtual(s, "obs/2/4", sends)
    assert [r.payload for r in rel] == list(range(2000))
    times = [r.release_ns for r in rel]
    assert times == sorted(times)
    # Never early: each release is at or after its own target ...
    for r in rel:
        t = sends[r.payload]
        assert r.release_ns >= t + int((6 + 4 * math.sin(2 * t * 1e-9)) * 1e9)
    # ... and exactly max(target, previous release).
    prev = -1
    for r in rel:
        t = sends[r.payload]
        tgt = t + int((6 + 4 * math.sin(2 * t * 1e-9)) * 1e9)
        assert r.release_ns == max(tgt, prev)
        prev = r.release_ns
    assert s.stats()["obs/2/4"]["reordered"] == 0


def test_slow_profile_is_not_reordered():
    s = Scheduler([link({"kind": "sin", "offset": 6.0, "amp": 1.0, "omega": 0.5})])
    rel = run_virtual(s, "obs/2/4", [k * 10_000_000 for k in range(1000)])
    assert [r.payload for r in rel] == list(range(1000))
    assert s.stats()["obs/2/4"]["reordered"] == 0


def test_bernoulli_loss_statistics_fixed_seed():
    spec = link({"kind": "constant", "value": 0.1}, loss={"model": "bernoulli", "p": 0.1})
    s = Scheduler([spec])
    n = 20000
    kept = sum(len(s.offer("obs/2/4", k, k * 1000, k * 1000)) for k in range(n))
    st = s.stats()["obs/2/4"]
    assert st["dropped_loss"] + kept == n
    # 3 sigma of Binomial(20000, 0.1) is 127.
    assert abs(st["dropped_loss"] - 2000) < 130
    # Reproducible: the same seed loses the same messages.
    s2 = Scheduler([spec])
    a = [bool(s2.offer("obs/2/4", k, k * 1000, k * 1000)) for k in range(500)]
    s3 = Scheduler([spec])
    b = [bool(s3.offer("obs/2/4", k, k * 1000, k * 1000)) for k in range(500)]
    assert a == b
    s4 = Scheduler([spec.replace(seed=8)])
    c = [bool(s4.offer("obs/2/4", k, k * 1000, k * 1000)) for k in range(500)]
    assert a != c


def test_gilbert_elliott_loss_is_bursty():
    loss = {"model": "gilbert", "p_gb": 0.02, "p_bg": 0.2, "loss_good": 0.0, "loss_bad": 1.0}
    spec = link({"kind": "constant", "value": 0.1}, loss=loss)
    imp = Impairment(spec)
    lost = np.array([imp.lost() for _ in range(100000)])
    # Stationary loss rate p_gb / (p_gb + p_bg) = 1/11.
    assert lost.mean() == pytest.approx(1 / 11, abs=0.01)
    assert spec.loss.mean_rate == pytest.approx(1 / 11)
    # Mean burst length 1 / p_bg = 5 (Bernoulli at the same rate would give 1.1).
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
    bursts = edges[1::2] - edges[::2]
    assert bursts.mean() == pytest.approx(5.0, rel=0.15)


def test_duplication_counted_and_released_twice():
    spec = link({"kind": "constant", "value": 0.0}, duplicate=0.25)
    s = Scheduler([spec])
    n = 8000
    out = []
    for k in range(n):
        out += s.offer("obs/2/4", k, k, k)
    st = s.stats()["obs/2/4"]
    assert len(out) == n + st["duplicated"]
    assert abs(st["duplicated"] - 2000) < 150
    assert len(s.due(10 * n)) == len(out)


@pytest.mark.parametrize("dist, extra", [("uniform", {}), ("normal", {}),
                                         ("pareto", {"shape": 2.5}),
                                         ("lognormal", {"shape": 1.0})])
def test_jitter_clipped_and_reproducible(dist, extra):
    jit = {"dist": dist, "scale": 0.05, **extra}
    spec = link({"kind": "constant", "value": 0.01}, jitter=jit)
    s = Scheduler([spec])
    d = np.array([s.offer("obs/2/4", k, 10 * NS, 10 * NS)[0].release_ns - 10 * NS
                  for k in range(5000)]) * 1e-9
    assert d.min() >= 0.0                     # never before the send time
    if dist in ("uniform", "normal"):
        assert (d == 0.0).sum() > 100        # clipped at zero, not reflected
        assert d.max() > 0.03
    else:
        assert d.min() >= 0.01 - 1e-9        # non-negative jitter
        assert d.max() > 0.2                 # heavy tail
    s2 = Scheduler([spec])
    d2 = np.array([s2.offer("obs/2/4", k, 10 * NS, 10 * NS)[0].release_ns - 10 * NS
                   for k in range(5000)]) * 1e-9
    np.testing.assert_array_equal(d, d2)


def test_jitter_cap():
    spec = link({"kind": "constant", "value": 1.0},
                jitter={"dist": "pareto", "scale": 0.1, "shape": 1.2, "cap": 0.3})
    s = Scheduler([spec])
    d = [s.offer("obs/2/4", k, 0, 0)[0].release_ns * 1e-9 for k in range(3000)]
    assert max(d) <= 1.3 + 1e-9


def test_loss_stream_independent_of_jitter():
    base = dict(loss={"model": "bernoulli", "p": 0.3})
    a = Scheduler([link({"kind": "constant", "value": 1.0}, **base)])
    b = Scheduler([link({"kind": "constant", "value": 1.0},
                        jitter={"dist": "normal", "scale": 0.01}, **base)])
    la = [bool(a.offer("obs/2/4", k, 0, 0)) for k in range(1000)]
    lb = [bool(b.offer("obs/2/4", k, 0, 0)) for k in range(1000)]
    assert la == lb


def test_queue_overflow_counted():
    spec = link({"kind": "constant", "value": 10.0}, queue_limit=100)
    s = Scheduler([spec])
    for k in range(250):
        s.offer("obs/2/4", k, k * 1000, k * 1000)
    st = s.stats()["obs/2/4"]
    assert st["held"] == 100 and st["dropped_overflow"] == 150 and st["in"] == 250
    out = s.due(20 * NS)
    assert [r.payload for r in out] == list(range(100))   # tail drop: the first 100 kept
    # Room again after releases.
    assert s.offer("obs/2/4", "x", 21 * NS, 21 * NS)
    assert s.stats()["obs/2/4"]["out"] == 100


def test_default_queue_limit_uses_rate():
    spec = link({"kind": "sin", "offset": 6.0, "amp": 5.0, "omega": 0.1}).replace(
        queue_limit=None)
    assert Scheduler([spec], rate_hz=1000.0).stats()["obs/2/4"]["queue_limit"] == 22000


def test_links_are_independent_and_ordered_across_links():
    a = link({"kind": "constant", "value": 1.0})
    b = parse_link({"kind": "act", "src": 1, "dst": 1,
                    "profile": {"kind": "constant", "value": 0.5}})
    s = Scheduler([a, b])
    s.offer("obs/2/4", "a", 0, 0)
    s.offer("act/1/1", "b", 0, 0)
    assert s.next_release_ns() == NS // 2
    assert [r.payload for r in s.due(2 * NS)] == ["b", "a"]
    with pytest.raises(KeyError):
        s.offer("obs/9/9", "z", 0, 0)


def test_set_profile_affects_only_new_messages():
    s = Scheduler([link({"kind": "constant", "value": 1.0})])
    s.offer("obs/2/4", "old", 0, 0)
    spec = s.set_profile("obs/2/4", Constant(0.1))
    assert spec.profile == Constant(0.1) and s.link("obs/2/4") == spec
    s.offer("obs/2/4", "new", 0, 0)
    assert [(r.release_ns, r.payload) for r in s.due(2 * NS)] == [(NS // 10, "new"), (NS, "old")]


def test_error_stats():
    s = Scheduler([link({"kind": "constant", "value": 0.0})])
    for k, err in enumerate([100, 200, 300, 400, 5000]):
        s.note_release("obs/2/4", k * 10, k * 10 + err)
    e = s.stats()["obs/2/4"]["error"]
    assert e["count"] == 5 and e["max_ns"] == 5000 and e["min_ns"] == 100
    assert e["p50_ns"] == 300 and e["p99_ns"] == 5000
    assert e["mean_ns"] == pytest.approx(1200)
    s.count_malformed("obs/2/4", "not_msgpack")
    assert s.stats()["obs/2/4"]["malformed_by_reason"] == {"not_msgpack": 1}


def test_paper_run_in_virtual_time():
    """The paper's 400 s at 100 Hz on its ten links (400k messages), in virtual time.

    Links overtake exactly where ``|d tau / dt| = amp * omega > 1``: 2 -> 4 (8) and
    2 <-> 3 (1.5); the others (at most 0.8) keep their order.  The speed of this
    loop is measured by ``bench/bench_netem.py --scheduler-only``, not here.
    """
    data = tomllib.loads((REPO / "deploy/scenarios/paper_a.toml").read_text())
    links = parse_links(data["links"], base_dir=None, seed=data["seed"])
    s = Scheduler(links, rate_hz=100.0)
    names = [l.name for l in links]
    step = 10_000_000
    late = 0
    for k in range(40000):
        now = k * step
        for nm in names:
            s.offer(nm, None, now, now)
        for r in s.due(now):
            late = max(late, now - r.release_ns)
    s.due(10**15)
    st = s.stats()
    assert s.totals()["in"] == s.totals()["out"] == 400000
    assert late < step
    overtaking = {n for n, d in st.items() if d["reordered"] > 0}
    assert overtaking == {"obs/2/4", "obs/2/3", "obs/3/2"}
    assert max(d["queue_limit"] for d in st.values()) == 2200
    assert all(d["dropped_overflow"] == 0 for d in st.values())


def test_stats_snapshot_matches_stats():
    from netem.scheduler import finish_stats

    s = Scheduler([link({"kind": "constant", "value": 0.0})])
    for k in range(100):
        s.offer("obs/2/4", k, k, k)
        s.note_release("obs/2/4", k, k + 1000 * (k % 7))
    s.count_malformed("obs/2/4", "bad_time")
    snap = s.stats_snapshot()
    assert finish_stats(snap) == s.stats()
    s.note_release("obs/2/4", 0, 99_999)          # later changes do not leak into the copy
    assert finish_stats(snap)["obs/2/4"]["error"]["max_ns"] == 6000


# --------------------------------------------------------------------------- replace_link

C1 = {"kind": "constant", "value": 1.0}


def lost_pattern(s, n, start=0):
    return [not s.offer("obs/2/4", k, 0, 0) for k in range(start, start + n)]


def test_replace_link_continues_the_streams_and_keeps_counters():
    loss = {"model": "bernoulli", "p": 0.3}
    ref = Scheduler([link(C1, loss=loss)])
    want = lost_pattern(ref, 1000)
    s = Scheduler([link(C1, loss=loss)])
    got = lost_pattern(s, 500)
    spec = s.link("obs/2/4").replace(duplicate=0.5, jitter=parse_link(
        {"kind": "obs", "src": 2, "dst": 4, "profile": C1,
         "jitter": {"dist": "uniform", "scale": 0.01}}).jitter)
    assert s.replace_link(spec) is spec and s.link("obs/2/4") == spec
    got += lost_pattern(s, 500, 500)
    assert got == want                       # the loss stream went on where it was
    st = s.stats()["obs/2/4"]
    assert st["in"] == 1000 and st["dropped_loss"] == sum(want)
    assert 150 < st["duplicated"] < 300      # about half of the ~350 kept after the change


def test_replace_link_reseeds_only_when_asked_or_the_seed_changes():
    loss = {"model": "bernoulli", "p": 0.3}
    fresh = lost_pattern(Scheduler([link(C1, loss=loss)]), 300)
    fresh8 = lost_pattern(Scheduler([link(C1, loss=loss, seed=8)]), 300)
    s = Scheduler([link(C1, loss=loss)])
    lost_pattern(s, 300)
    s.replace_link(s.link("obs/2/4"), reseed=True)          # same seed, restarted
    assert lost_pattern(s, 300) == fresh
    s.replace_link(s.link("obs/2/4").replace(seed=8))       # new seed: its stream
    assert lost_pattern(s, 300) == fresh8
    assert fresh != fresh8
    assert s.stats()["obs/2/4"]["in"] == 900


def test_replace_link_jitter_stream():
    jit = {"dist": "normal", "scale": 0.05}

    def delays(s, n):
        return [s.offer("obs/2/4", None, 0, 0)[0].release_ns for _ in range(n)]

    ref = delays(Scheduler([link(C1, jitter=jit)]), 2000)
    s = Scheduler([link(C1, jitter=jit)])
    got = delays(s, 1000)
    # Loss switched on, jitter unchanged: the jitter samples are the same ones.
    s.replace_link(s.link("obs/2/4").replace(loss=parse_link(
        {"kind": "obs", "src": 2, "dst": 4, "profile": C1,
         "loss": {"model": "bernoulli", "p": 0.0}}).loss))
    got += delays(s, 1000)
    assert got == ref
    # A new distribution: its samples, from the same generator (not restarted).
    uni = parse_link({"kind": "obs", "src": 2, "dst": 4, "profile": C1,
                      "jitter": {"dist": "uniform", "scale": 0.001}}).jitter
    s.replace_link(s.link("obs/2/4").replace(jitter=uni))
    after = delays(s, 500)
    assert all(abs(d - NS) <= NS // 1000 for d in after)
    restarted = delays(Scheduler([link(C1, jitter={"dist": "uniform", "scale": 0.001})]), 500)
    assert after != restarted


def test_replace_link_keeps_the_gilbert_state():
    stick = {"model": "gilbert", "p_gb": 1.0, "p_bg": 0.0, "loss_good": 0.0, "loss_bad": 1.0}
    calm = dict(stick, p_gb=0.0)      # never goes bad; in the bad state, never recovers
    s = Scheduler([link(C1, loss=stick)])
    assert lost_pattern(s, 3) == [False, True, True]        # good, then bad for good
    calm_spec = parse_link({"kind": "obs", "src": 2, "dst": 4, "profile": C1, "loss": calm})
    s.replace_link(s.link("obs/2/4").replace(loss=calm_spec.loss))
    assert lost_pattern(s, 5) == [True] * 5                 # still in the bad state
    s.replace_link(s.link("obs/2/4"), reseed=True)
    assert lost_pattern(s, 5) == [False] * 5                # restarted in the good state


def test_switching_ordering_never_releases_early_nor_loses_held_messages():
    """exact -> fifo -> exact on 2 -> 4, where messages overtake, with messages held."""
    s = Scheduler([link(SIN24)])
    name = "obs/2/4"
    step = 10_000_000
    scheduled: dict[int, int] = {}    # payload -> release time given at offer
    target: dict[int, int] = {}       # payload -> send + tau(send)
    phase_of: dict[int, str] = {}
    out: list[Release] = []
    now = k = 0
    for ordering in ("exact", "fifo", "exact"):
        if s.link(name).ordering != ordering:
            held = s.stats()[name]["held"]
            assert held > 0                                    # a switch with messages queued
            s.replace_link(s.link(name).replace(ordering=ordering))
        for _ in range(300):                                   # 3 s at 100 Hz
            (r,) = s.offer(name, k, now, now)
            scheduled[k] = r.release_ns
            target[k] = now + int((6 + 4 * math.sin(2 * now * 1e-9)) * 1e9)
            phase_of[k] = ordering
            rel = s.due(now)
            assert all(x.release_ns <= now for x in rel)
            out += rel
            k += 1
            now += step
    out += s.due(10**15)
    st = s.stats()[name]
    assert st["in"] == st["out"] == k and st["held"] == 0
    assert sorted(r.payload for r in out) == list(range(k))          # none lost, none twice
    for r in out:
        assert r.release_ns == scheduled[r.payload]                 # times kept at the switch
        assert r.release_ns >= target[r.payload]                    # never before its time
    # fifo messages come out after everything offered before them, held exact ones included.
    latest = 0
    for q in range(k):
        if phase_of[q] == "fifo":
            assert scheduled[q] >= latest
        latest = max(latest, scheduled[q])
    # And exact is back in the last phase: its messages overtake again.
    last = [q for q in range(k) if q >= 600]
    assert any(scheduled[b] < scheduled[a] for a, b in zip(last, last[1:]))
    assert st["reordered"] > 0


def test_replace_link_smaller_queue_limit_keeps_held_messages():
    s = Scheduler([link(C1)])
    for k in range(10):
        s.offer("obs/2/4", k, 0, 0)
    s.replace_link(s.link("obs/2/4").replace(queue_limit=3))
    assert [s.offer("obs/2/4", "x", 0, 0) for _ in range(4)] == [[]] * 4
    st = s.stats()["obs/2/4"]
    assert st["held"] == 10 and st["dropped_overflow"] == 4 and st["queue_limit"] == 3
    assert [r.payload for r in s.due(2 * NS)] == list(range(10))
    assert s.offer("obs/2/4", "y", 3 * NS, 3 * NS)


# ---------------------------------------------------------------------------- paper semantics


def paper_run(profile, period_ns=10_000_000, duration_s=60.0, step_ns=5_000_000, **kw):
    """Samples sent every ``period_ns`` (payload = send time), the scheduler stepped on a
    ``step_ns`` virtual clock; returns (release times, delivered send times)."""
    s = Scheduler([link(profile, semantics="paper", **kw)], grid_ns=period_ns)
    rel, sent = [], []
    now = 0
    end = int(duration_s * NS)
    while now <= end:
        for r in s.due(now):            # the tick first, as the drivers do ...
            rel.append(r.release_ns)
            sent.append(r.payload)
        if now % period_ns == 0:        # ... then this tick's publication
            s.offer("obs/2/4", now, now, now)
        now += step_ns
    return s, np.array(rel), np.array(sent)


def test_paper_semantics_follow_t_minus_tau_within_one_period():
    """On 6 + 4 sin 2t the delivered send time is the latest sample <= t - tau(t): within
    one publish period below it, at every release, also where t - tau(t) decreases."""
    P = 10_000_000
    s, rel, sent = paper_run(SIN24, period_ns=P)
    t = rel * 1e-9
    target = rel - (6.0 + 4.0 * np.sin(2.0 * t)) * NS
    ok = target >= 0
    assert np.all(sent[ok] <= target[ok] + 1)            # never newer than t - tau(t)
    assert np.all(sent[ok] > target[ok] - P - 1)          # at most one period older
    assert np.all(rel % P == 0)                           # released on the grid
    # where t - tau(t) runs backwards the delivered send times go back too
    back = np.diff(sent) < 0
    assert back.sum() > 100 and s.stats()["obs/2/4"]["backwards"] == back.sum()
    # and every grid instant with a new sample due released it (none skipped)
    grid = np.arange(P * math.ceil(6.5e9 / P), 59 * NS, P)
    due = grid - np.floor((6.0 + 4.0 * np.sin(2.0 * grid * 1e-9)) * NS)
    latest = (due // P) * P
    real = (latest[1:] >= 0) & (latest[:-1] >= 0)
    changes = grid[np.flatnonzero((np.diff(latest) != 0) & real) + 1]
    assert changes.size > 1000
    assert set(changes) <= set(rel)


def test_paper_semantics_hold_between_changes_and_bounded_memory():
    """A constant delay releases each sample once, tau after it was sent (on the grid);
    the history keeps only what a later grid instant can still select."""
    P = 10_000_000
    s, rel, sent = paper_run({"kind": "constant", "value": 0.5}, period_ns=P, duration_s=30.0)
    np.testing.assert_array_equal(rel - sent, 500_000_000)
    assert len(set(sent)) == len(sent)
    held = s.stats()["obs/2/4"]["held"]
    assert held <= 0.5 * 1e9 / P + 3


def test_paper_semantics_loss_keeps_the_previous_sample():
    P = 10_000_000
    s, rel, sent = paper_run({"kind": "constant", "value": 0.2}, period_ns=P, duration_s=20.0,
                             loss={"model": "bernoulli", "p": 0.5})
    st = s.stats()["obs/2/4"]
    assert 0.4 < st["dropped_loss"] / st["in"] < 0.6
    assert st["out"] == len(rel) < st["in"]
    assert np.all(rel - sent >= 200_000_000)              # an older sample stays due


def test_paper_and_network_links_release_in_time_order():
    a = link({"kind": "constant", "value": 0.015}, semantics="paper")
    b = parse_link({"kind": "obs", "src": 1, "dst": 4, "seed": 1,
                    "profile": {"kind": "constant", "value": 0.0123}})
    s = Scheduler([a, b], grid_ns=10_000_000)
    for k in range(5):
        s.offer("obs/2/4", ("a", k), k * 10_000_000, k * 10_000_000)
        s.offer("obs/1/4", ("b", k), k * 10_000_000, k * 10_000_000)
    out = s.due(10**9)
    times = [r.release_ns for r in out]
    assert times == sorted(times)
    assert [r.payload for r in out if r.link == "obs/2/4"] == [("a", k) for k in range(5)]
    assert s.next_release_ns() is None or s.next_release_ns() > 10**9
