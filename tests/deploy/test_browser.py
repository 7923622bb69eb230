"""The Rerun web viewer in a real browser (headless Chromium) on a live run.

First a reference: the web viewer of a sink with nothing connected (the live
blueprint and the Run tab only).  Then ``run_cluster.sh --viewer web`` on the
paper's scenario at time scale 1: the browser opens the printed URL as soon as
it is printed and stays open for the whole run.  Every 2 s the test reads the
viewer's time cursor from the page (viewer_lag.py) and computes the lag: the
run's scenario time minus the newest scenario time the viewer draws.  It fails
when no data shows during the run, when the plots stay as empty as the
reference, or when, once the viewer has loaded and caught up, the lag's median
exceeds 2 s or its maximum 5 s (docs/deploy.md, "The live view").  The
screenshot at the end of the run is written to ``viewer.png`` in the test's
directory and, with ``MAS_UPDATE_FIGURES=1``, to docs/figures/viewer.png (the
README's picture).  The whole 400 s run is bench/bench_viewer.py's.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

import pytest

from chromium import (
    Chromium, changed_fraction, colored_fraction, decode_png, find_chromium, new_colored_fraction,
)
from deploy_testlib import (
    BIN, REPO, SCENARIO, grep, grep_log, kill_leftovers, pgid_members, ports, read_pids, start_cluster,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.multiprocess, pytest.mark.slow]

W, H = 1024, 640
#: The plot area with the blueprint's collapsed side panels: below the top
#: bar and the tab strip, above the time panel.
PLOTS = (0, 70, W, H - 40)
#: Drawn series colour about 1 % of the plot area or more (4 plots, 4-5 series
#: each; a single 1-px line across one plot is ~0.1 %); empty plots none.  The
#: test counts the coloured pixels that are not coloured in the reference (the
#: welcome page's icons, ~0.5 %) and asks for 0.4 %.
MIN_COLORED = 0.004


def _chromium() -> str:
    exe = find_chromium()
    if exe is None:
        pytest.fail("no chromium on PATH (Debian: apt-get install -y chromium; .ci/run installs "
                    "it); set MAS_CHROMIUM to use another build")
    return exe


def _screens_until(browser: Chromium, pred, timeout: float, step: float = 2.0):
    """Screenshots every ``step`` s until ``pred(img)``; return (png, img, ok)."""
    end = time.monotonic() + timeout
    png = img = None
    while time.monotonic() < end:
        time.sleep(step)
        png = browser.screenshot()
        img = decode_png(png)
        if pred(img):
            return png, img, True
    return png, img, False


def _reference(tmp_path, exe: str) -> tuple[bytes, object]:
    _, gp, wp = ports(8)
    lp = ports(10)[2]
    rec = tmp_path / "reference" / "recording.rrd"
    log = tmp_path / "reference.log"
    with open(log, "w") as fh:
        sink = subprocess.Popen(
            [str(BIN / "agentd"), "viewer", str(SCENARIO), "--viewer", "web", "--recording-id",
             "reference", "--save", str(rec), "--grpc-port", str(gp), "--web-port", str(wp),
             "--live-port", str(lp)],
            stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
    try:
        m = wait_for(lambda: grep_log(log, r"^viewer: web viewer at (\S+)"), 40, "the reference sink")
        with Chromium(exe, W, H, log=tmp_path / "chromium-reference.log") as b:
            b.open(m.group(1))
            # the viewer has loaded when the page is no longer blank
            png, img, ok = _screens_until(b, lambda im: im.std() > 5.0, 40)
            assert ok, "the web viewer did not render at all"
            time.sleep(4.0)
            png = b.screenshot()
            return png, decode_png(png)
    finally:
        sink.send_signal(signal.SIGTERM)
        try:
            sink.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(sink.pid, signal.SIGKILL)
            sink.wait()


#: Scenario seconds of the live run: twice the live view's window (agentd.viewer
#: LIVE_WINDOW_S), so that the frames draw a full window for half the run.
DURATION = 120
#: The live view's budget once it has caught up (scenario seconds at time scale 1).
LAG_P50, LAG_MAX = 2.0, 5.0


def test_web_viewer_follows_the_live_run(tmp_path):
    import json

    from viewer_lag import as_rows, sample, summarize

    exe = _chromium()
    ref_png, ref = _reference(tmp_path, exe)
    (tmp_path / "reference.png").write_bytes(ref_png)
    ref_colored = colored_fraction(ref, PLOTS)

    run_dir = tmp_path / "run"
    rp, gp, wp = ports(9)
    log = tmp_path / "run_cluster.out"
    p = start_cluster(["--duration", str(DURATION), "--viewer", "web", "--keep-viewer",
                       "--no-compare", "--run-dir", str(run_dir), "--router-port", str(rp),
                       "--grpc-port", str(gp), "--web-port", str(wp)], log)
    samples = []
    try:
        m = wait_for(lambda: p.poll() is not None or grep(log, r"^\s*web viewer\s+(http\S+)"),
                     120, "the web viewer's URL")
        assert p.poll() is None, log.read_text()[-3000:]
        url = m.group(1)
        assert url.startswith(f"http://127.0.0.1:{wp}/"), url
        with Chromium(exe, W, H, log=tmp_path / "chromium-live.log") as b:
            b.open(url)
            epoch_f = run_dir / "epoch"
            epoch = int(wait_for(lambda: p.poll() is not None or (
                epoch_f.exists() and epoch_f.read_text().strip()), 240, "the epoch"))
            assert p.poll() is None, log.read_text()[-3000:]
            while not grep(log, r"^run \S+ finished") and p.poll() is None:
                t_next = time.monotonic() + 2.0
                samples.append(sample(b, epoch, 1.0))
                time.sleep(max(0.0, t_next - time.monotonic()))
            final = b.screenshot()
        (tmp_path / "viewer.png").write_bytes(final)
        (tmp_path / "lag.json").write_text(json.dumps(as_rows(samples), indent=1))
        if os.environ.get("MAS_UPDATE_FIGURES") == "1":
            (REPO / "docs" / "figures").mkdir(parents=True, exist_ok=True)
            shutil.copyfile(tmp_path / "viewer.png", REPO / "docs" / "figures" / "viewer.png")
        os.kill(p.pid, signal.SIGINT)  # --keep-viewer: Ctrl-C ends it
        # the sink closes its recording and its servers (up to 10 s each) before the
        # script exits; a full suite on a loaded 2-core host needs more than that
        rc = p.wait(timeout=120)
    finally:
        kill_leftovers(run_dir, p)
    assert rc == 0, log.read_text()[-3000:]
    assert not pgid_members(set(read_pids(run_dir).values()))

    # data showed during the run, and drawn: the plots are no longer the reference's
    shown = [s for s in samples if s.cursor is not None]
    assert shown, f"no data in the web viewer during the run; see {tmp_path}"
    img = decode_png(final)
    assert new_colored_fraction(img, ref, PLOTS) > MIN_COLORED, (
        f"the plots look empty: {new_colored_fraction(img, ref, PLOTS):.4f} of the plot area "
        f"newly coloured (reference {ref_colored:.4f}); see {tmp_path}")
    assert changed_fraction(img, ref, PLOTS) > 0.01
    # the lag once the viewer has loaded (WebAssembly compile) and drawn what the run
    # had sent by then: from the first sample within the budget's maximum
    caught = next((k for k, s in enumerate(shown) if s.lag <= LAG_MAX), None)
    assert caught is not None, (f"the viewer never caught up: lags "
                                f"{[round(s.lag, 1) for s in shown]}; see {tmp_path}")
    first, at = shown[0].now, shown[caught].now
    steady = shown[caught:]
    summ = summarize(steady)
    assert at < DURATION / 2, f"the viewer caught up only at t = {at:.0f} s; see {tmp_path}"
    assert len(steady) >= 10, (len(steady), at)
    print(f"live view: data from t = {first:.1f} s, caught up at t = {at:.1f} s; then lag "
          f"p50 {summ['lag_p50']:.2f} s, p90 {summ['lag_p90']:.2f} s, max "
          f"{summ['lag_max']:.2f} s over {len(steady)} samples; {summ.get('fps', 0):.1f} "
          f"frames/s, longest frame {summ.get('frame_gap_max_ms', 0):.0f} ms")
    assert summ["lag_p50"] <= LAG_P50 and summ["lag_max"] <= LAG_MAX, (summ, str(tmp_path))
