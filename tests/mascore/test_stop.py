"""mascore.stop: a stop flag that signal handlers can set while the main thread waits on it."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from mascore.stop import StopRequest

# 5,000 signals at up to 20 kHz while the main thread spends its time inside wait(0): with
# threading.Event in place of StopRequest this fails every time (Event.set in the
# handler blocks on the lock that the interrupted Event.wait holds; the next signals
# stack handlers on top until RecursionError); with StopRequest it runs to the end.
POUND = r"""
import os, signal, sys, threading, time
from mascore.stop import StopRequest
stop = StopRequest()
n_sig = [0]
def handler(signum, frame):
    stop.handler(signum, frame)
    stop._flag = False          # re-arm, so that every signal goes through set()
    n_sig[0] += 1
signal.signal(signal.SIGUSR1, handler)
sys.setswitchinterval(0.0001)   # the pounding thread must get the GIL from the waiting loop
pid = os.getpid()
def pound():
    for _ in range(5000):
        os.kill(pid, signal.SIGUSR1)
        time.sleep(0.00005)
t = threading.Thread(target=pound, daemon=True)
t.start()
while t.is_alive():
    stop.wait(0)
print("done", n_sig[0])
"""


def _timed(fn) -> float:
    t0 = time.monotonic()
    fn()
    return time.monotonic() - t0


def test_wait_returns_on_timeout_and_on_set():
    """wait(T) takes T (never less), and a set() is seen within one slice; both judged
    against what this host's plain sleeps take in the same test, not against fixed wall
    times (the best of three of each: a loaded host's stray delays do not decide).
    Checked by breaking wait to sleep 10 slices at a time: it fails."""
    slice_s = 0.01
    stop = StopRequest(slice_s=slice_s)
    took, ref = [], []
    for _ in range(3):
        ref.append(_timed(lambda: time.sleep(0.05)))
        t0 = time.monotonic()
        assert stop.wait(0.05) is False
        took.append(time.monotonic() - t0)
    assert min(took) >= 0.05                        # never early
    assert min(took) < 1.5 * min(ref), (took, ref)  # about a plain sleep, not slices more
    assert not stop.is_set()
    # set() from another thread while wait(60) sleeps: seen within one slice of the set,
    # i.e. about what one plain sleep of a slice takes here (60 s: a hang guard only)
    late, one_slice = [], []
    for _ in range(3):
        stop = StopRequest(slice_s=slice_s)
        one_slice.append(_timed(lambda: time.sleep(slice_s)))
        at = []
        timer = threading.Timer(0.05, lambda: (at.append(time.monotonic()), stop.set()))
        timer.start()
        assert stop.wait(60.0) is True
        late.append(time.monotonic() - at[0])
        timer.join()
        assert stop.is_set() and stop.wait(0) is True
    assert min(late) < 2 * min(one_slice), (late, one_slice)


def test_handler_records_the_signal():
    stop = StopRequest()
    stop.handler(15, None)
    assert stop.is_set() and stop.signum == 15


def test_slice_must_be_positive():
    with pytest.raises(ValueError, match="slice_s: must be > 0"):
        StopRequest(slice_s=0)


@pytest.mark.multiprocess
def test_set_from_a_signal_handler_while_the_main_thread_waits_never_deadlocks():
    r = subprocess.run([sys.executable, "-c", POUND], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("done"), r.stdout + r.stderr[-2000:]
    assert int(r.stdout.split()[1]) > 1000           # the handler really ran, often


def test_orphan_grace_must_be_positive_or_none():
    with pytest.raises(ValueError, match="orphan_grace_s: must be > 0 or None"):
        StopRequest(orphan_grace_s=0)
    assert StopRequest(orphan_grace_s=None).orphan_grace_s is None


# A parent that forks a child with a parent-death signal (SIGTERM).  The child takes the
# stop and then never acts on it, like a shutdown stuck in a flush; it reports its pid
# once its handler is in place.  "orphan": the test kills the parent outright;
# "alive": the parent sends the SIGTERM itself and stays.
STUCK = r"""
import ctypes, os, signal, sys, time
from mascore.stop import StopRequest
r, w = os.pipe()
pid = os.fork()
if pid == 0:
    os.close(r)
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)
    stop = StopRequest(orphan_grace_s=1.0)
    signal.signal(signal.SIGTERM, stop.handler)
    os.write(w, b"%d\n" % os.getpid())
    while True:
        time.sleep(0.05)          # the stop is set and ignored
os.close(w)
child = int(os.read(r, 64))
print(child, flush=True)
if sys.argv[1] == "alive":
    os.kill(child, signal.SIGTERM)
time.sleep(600)
"""


def _live(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.multiprocess
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG)")
@pytest.mark.parametrize("case", ["orphan", "alive"])
def test_a_stop_that_reaches_an_orphan_ends_it_after_the_grace(case):
    """The launcher killed outright: its children's stop has nobody to escalate it, so the
    kernel ends them orphan_grace_s after; with the parent alive a stop is left to it."""
    import os
    import signal

    p = subprocess.Popen([sys.executable, "-c", STUCK, case], stdout=subprocess.PIPE, text=True)
    child = int(p.stdout.readline())
    try:
        if case == "orphan":
            p.kill()
            p.wait(10)
        t0, limit = time.monotonic(), 30 if case == "orphan" else 3   # 3: three graces
        while _live(child) and time.monotonic() - t0 < limit:
            time.sleep(0.05)
        gone = time.monotonic() - t0
        if case == "orphan":
            assert not _live(child), "the orphan outlived its grace by 29 s"
            assert gone >= 0.5, gone              # the grace, not the SIGTERM, ended it
        else:
            assert _live(child), f"a child with its parent alive ended {gone:.1f} s after the stop"
    finally:
        for pid in (child, p.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        p.wait(10)
        p.stdout.close()
