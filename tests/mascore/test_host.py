"""mascore.host: the hypervisor's steal from /proc/stat."""

from __future__ import annotations

import math
import time

import pytest

from mascore.host import host_steal, steal_fraction


def test_reads_the_steal_column_of_the_cpu_line(tmp_path):
    f = tmp_path / "stat"
    #            user nice system idle iowait irq softirq steal guest
    f.write_text("cpu  100 0 50 800 10 5 5 30 0 0\ncpu0 1 2 3 4 5 6 7 8\n")
    assert host_steal(str(f)) == (30, 1000)


@pytest.mark.parametrize("text", ["", "intr 1 2 3\n", "cpu 1 2 3\n", "cpu a b c d e f g h\n"])
def test_unreadable_or_foreign_files_give_none(tmp_path, text):
    f = tmp_path / "stat"
    f.write_text(text)
    assert host_steal(str(f)) is None
    assert host_steal(str(tmp_path / "missing")) is None


def test_fraction_between_two_readings():
    assert steal_fraction((30, 1000), (80, 1200)) == pytest.approx(0.25)
    assert math.isnan(steal_fraction(None, (80, 1200)))
    assert math.isnan(steal_fraction((30, 1000), (30, 1000)))   # no time passed


def test_this_host_gives_a_reading_that_advances():
    """Two readings of this host's /proc/stat with CPU time spent between them: the
    total strictly grows, steal never goes back, and the fraction is a real number in
    [0, 1] (not NaN, which is what no time passing gives).  Checked by breaking
    host_steal to return the same total every time: it fails."""
    a = host_steal()                    # the runtime targets Linux (netns, SCHED_FIFO, /proc)
    assert a is not None
    # Burn CPU until the host's jiffies move (10 ms a jiffy at 100 Hz); the 30 s is a
    # guard against a hang only, never a speed limit.
    end = time.monotonic() + 30.0
    b = host_steal()
    while b[1] == a[1] and time.monotonic() < end:
        sum(range(200_000))
        b = host_steal()
    assert b[1] > a[1], (a, b)
    assert b[0] >= a[0], (a, b)
    f = steal_fraction(a, b)
    assert not math.isnan(f) and 0.0 <= f <= 1.0, f
