"""The live view's lag, read from the Rerun web viewer in headless Chromium.

The viewer follows the newest data, so its time cursor on ``scenario_time`` is the
newest scenario time it has ingested, and the frame on the screen draws up to it
(a frame ingests, then draws).  One script on the page reads the cursor
(:mod:`viewer_state`) and the page's clock (``Date.now()``) at the same instant,
between two frames; the run is then at scenario time ``now = (wall - epoch) *
time_scale``, and the lag is ``now - cursor``.  (The reply itself may wait seconds
for a busy main thread; the instant of the reading does not.)  A
``requestAnimationFrame`` counter on the page gives the frames and the longest gap
between two (a frame of the viewer that takes 2 s blocks the counter for 2 s).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import asdict, dataclass

from viewer_state import STATE_JS, recordings

TIMELINE = "scenario_time"

#: Installed once on the page: a frame counter and the longest gap between frames since
#: the last sample (the sample resets it).  Returns the counters, the page's wall clock
#: (ms since the Unix epoch) and the viewer's state, read at one instant.
SAMPLE_JS = """(() => {
  if (window._masFrames === undefined) {
    window._masFrames = 0; window._masLast = performance.now(); window._masGap = 0;
    const tick = (t) => {
      window._masGap = Math.max(window._masGap, t - window._masLast);
      window._masLast = t; window._masFrames++; requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
  }
  const out = [window._masFrames, window._masGap, performance.now() - window._masLast,
               Date.now(), %s];
  window._masGap = 0;
  return out;
})()""" % STATE_JS


def evaluate(browser, expr: str):
    r = browser.send("Runtime.evaluate", {"expression": expr, "returnByValue": True},
                     session=browser.session, timeout=60.0)
    return r.get("result", {}).get("value")


@dataclass(frozen=True)
class Sample:
    wall: float          # the page's clock at the reading (s since the Unix epoch)
    now: float           # the run's scenario time then
    cursor: float | None  # the viewer's time cursor (scenario s), None before data
    ingested: float | None  # end of the viewer's scenario_time range
    frames: int          # frames drawn so far
    gap_ms: float        # longest gap between frames since the previous sample
    since_ms: float      # since the last frame, at the reading
    query_ms: float      # how long the page took to answer (the main thread was busy)

    @property
    def lag(self) -> float | None:
        if self.cursor is None:
            return None
        return self.now - self.cursor


def sample(browser, epoch_ns: int, scale: float) -> Sample:
    t0 = time.monotonic()
    out = evaluate(browser, SAMPLE_JS)
    query_ms = (time.monotonic() - t0) * 1e3
    if not isinstance(out, list) or len(out) != 5:
        raise RuntimeError(f"the page answered {out!r}")
    frames, gap, since, wall_ms, raw = out
    cursor = ingested = None
    if isinstance(raw, list):
        for rec in recordings(bytes(raw)):
            tl = rec.timelines.get(TIMELINE)
            if tl is None:
                continue
            if rec.cursor_timeline == TIMELINE and rec.cursor_ns is not None:
                cursor = rec.cursor_ns / 1e9
            elif tl.cursor_ns is not None:
                cursor = tl.cursor_ns / 1e9
            if tl.end_ns is not None:
                ingested = tl.end_ns / 1e9
    wall = float(wall_ms) / 1e3
    return Sample(wall, (wall - epoch_ns / 1e9) * scale, cursor, ingested, int(frames),
                  float(gap), float(since), query_ms)


def quantile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    k = min(len(s) - 1, max(0, round(q * (len(s) - 1))))
    return s[k]


def summarize(samples: list[Sample], since: float = 0.0) -> dict:
    """p50 and max of the lag (scenario seconds) over the samples taken at scenario
    time >= ``since``, the frame rate and the longest frame gap."""
    use = [s for s in samples if s.now >= since]
    lags = [s.lag for s in use if s.lag is not None]
    out = {"samples": len(use), "with_data": len(lags),
           "lag_p50": statistics.median(lags) if lags else None,
           "lag_p90": quantile(lags, 0.9) if lags else None,
           "lag_max": max(lags) if lags else None,
           "first_data_at": next((s.now for s in use if s.cursor is not None), None)}
    if len(use) >= 2:
        dt = use[-1].wall - use[0].wall
        out["fps"] = (use[-1].frames - use[0].frames) / dt if dt > 0 else None
        out["frame_gap_max_ms"] = max(s.gap_ms for s in use[1:])
        out["frame_gap_p50_ms"] = statistics.median(s.gap_ms for s in use[1:])
    return out


def as_rows(samples: list[Sample]) -> list[dict]:
    return [dict(asdict(s), lag=s.lag) for s in samples]
