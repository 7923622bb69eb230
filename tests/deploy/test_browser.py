"""The Rerun web viewer in a real browser (headless Chromium) on a live run.

First a reference: the web viewer of a sink with nothing connected (the
blueprint and the Run tab only).  Then ``run_cluster.sh --viewer web`` on the
paper's scenario: the browser opens the printed URL as soon as the run starts
and the test waits until the plot area shows drawn series (saturated colours;
the viewer's chrome is grey or white), streamed from the live processes
through the sink's gRPC server.  It fails when the screenshot is no different
from the reference.  (A software-rendered WebAssembly viewer on a loaded host
can lag the stream by tens of seconds; the test says whether the data showed
during the run or after it.)  The last screenshot, at the end of the run,
is written to ``viewer.png`` in the test's directory and, with
``MAS_UPDATE_FIGURES=1``, to docs/figures/viewer.png (the README's picture).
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
from test_run_cluster import _followers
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
    rec = tmp_path / "reference" / "recording.rrd"
    log = tmp_path / "reference.log"
    with open(log, "w") as fh:
        sink = subprocess.Popen(
            [str(BIN / "agentd"), "viewer", str(SCENARIO), "--viewer", "web", "--recording-id",
             "reference", "--save", str(rec), "--grpc-port", str(gp), "--web-port", str(wp)],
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


def test_web_viewer_shows_the_live_run(tmp_path):
    exe = _chromium()
    ref_png, ref = _reference(tmp_path, exe)
    (tmp_path / "reference.png").write_bytes(ref_png)
    ref_colored = colored_fraction(ref, PLOTS)

    run_dir = tmp_path / "run"
    rp, gp, wp = ports(9)
    log = tmp_path / "run_cluster.out"
    p = start_cluster(["--time-scale", "10", "--duration", "200", "--viewer", "web",
                       "--keep-viewer", "--no-compare", "--run-dir", str(run_dir),
                       "--router-port", str(rp), "--grpc-port", str(gp), "--web-port", str(wp)],
                      log)
    try:
        m = wait_for(lambda: p.poll() is not None or grep(log, r"^\s*web viewer\s+(http\S+)"),
                     120, "the web viewer's URL")
        assert p.poll() is None, log.read_text()[-3000:]
        url = m.group(1)
        assert url.startswith(f"http://127.0.0.1:{wp}/"), url
        # The browser (WebAssembly compile, software rendering) opens once the
        # agents are up, so as not to slow their start on a small host.
        logs = [run_dir / "logs" / f"agent{i}.log" for i in (0, *_followers())]
        wait_for(lambda: p.poll() is not None or all(grep_log(f, r"^agent \d+: up \(") for f in logs), 180,
                 "the agents to start")
        assert p.poll() is None, log.read_text()[-3000:]
        with Chromium(exe, W, H, log=tmp_path / "chromium-live.log") as b:
            b.open(url)
            png, img, ok = _screens_until(
                b, lambda im: new_colored_fraction(im, ref, PLOTS) > MIN_COLORED, 180)
            (tmp_path / "live.png").write_bytes(png)
            during = not grep(log, r"^run \S+ finished")
            assert ok, (f"no live data in the web viewer: {new_colored_fraction(img, ref, PLOTS):.4f}"
                        f" of the plot area newly coloured (reference {ref_colored:.4f} coloured);"
                        f" see {tmp_path}")
            assert changed_fraction(img, ref, PLOTS) > 0.01
            print(f"live data in the web viewer {'during' if during else 'after'} the run: "
                  f"{new_colored_fraction(img, ref, PLOTS):.4f} of the plot area (reference "
                  f"{ref_colored:.4f})")
            # the whole run, for the README
            wait_for(lambda: p.poll() is not None or grep(log, r"^run \S+ finished"), 120,
                     "the end of the run")
            assert p.poll() is None, log.read_text()[-3000:]
            # the viewer has caught up when two screenshots 3 s apart agree (a
            # software-rendered viewer ingests slowly: for the README's figure,
            # MAS_UPDATE_FIGURES=1, it is given up to 10 minutes)
            prev = None
            for _ in range(200 if os.environ.get("MAS_UPDATE_FIGURES") == "1" else 20):
                time.sleep(3.0)
                final = b.screenshot()
                im = decode_png(final)
                if prev is not None and changed_fraction(im, prev, PLOTS) < 0.002:
                    break
                prev = im
        (tmp_path / "viewer.png").write_bytes(final)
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
