"""``agentd probe``: measure the transport before a run and choose its time scale.

``deploy/run_cluster.sh --time-scale auto`` starts a router configured as the
run's (same TLS and access control, another loopback port), runs this probe
against it and starts the run at the scale it picks.  The probe opens two
Zenoh client sessions (publisher and subscriber, so every message crosses the
router, as each hop of a delayed message does), publishes one message per
agent every publication period, in bursts on the period grid as the agents do,
for ``seconds`` of wall clock, and measures each message's one-hop latency.

How the scale is chosen (:func:`choose_time_scale`, pure), from the verdict's
model of lateness (:mod:`agentd.verdict`): a delivery has half a tick of wall
clock between netem's release and the tick that uses it, ``1 / (2 tick_hz)``
whatever the time scale, and one that misses costs a tick, ``s / tick_hz``
scenario seconds.  So the host's miss rate ``f`` (hops slower than half the
slack, :data:`SLACK_MARGIN`, for the agents' own tick lateness) sets the
largest scale at which the mean added delay stays within half the verdict's
budget of the smallest mean link delay ``d``::

    s <= DELIVERY_BUDGET * d * tick_hz / (2 f)

and a sample must reach netem within its link's delay, ``tau_min / s`` wall::

    s <= tau_min / (TAU_MARGIN * p99)

The scale is the smaller, rounded down, between 1 and :data:`AUTO_MAX_SCALE`.
The probe runs on an otherwise idle run (before the agents start): the margins
stand for the load they add, and the verdict checks the run itself.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from array import array
from dataclasses import dataclass

import numpy as np

from agentd.verdict import DELIVERY_BUDGET, delay_stats

__all__ = ["ProbeResult", "ScaleChoice", "choose_time_scale", "link_delays", "run_probe",
           "AUTO_MAX_SCALE"]

#: The largest time scale ``auto`` picks (the suite's and the README's fast runs).
AUTO_MAX_SCALE = 20.0
#: A hop counts as a likely miss beyond this fraction of the half-tick slack.
SLACK_MARGIN = 0.5
#: A hop's p99 times this must fit in the smallest link delay (wall clock).
TAU_MARGIN = 3.0
_HEAD = struct.Struct("<q")


@dataclass(frozen=True)
class ProbeResult:
    """One-hop latencies of the probe (wall ms) and what was sent."""

    latency_ms: np.ndarray
    sent: int
    received: int
    seconds: float

    def percentile(self, q: float) -> float | None:
        return float(np.percentile(self.latency_ms, q)) if self.latency_ms.size else None


@dataclass(frozen=True)
class ScaleChoice:
    """The chosen time scale and the figures behind it (:func:`choose_time_scale`)."""

    scale: float
    p50_ms: float | None
    p99_ms: float | None
    slack_ms: float
    miss_fraction: float
    mean_delay_min_s: float
    tau_min_s: float
    limits: dict

    def line(self) -> str:
        lim = ", ".join(f"{k} {v:.3g}" for k, v in self.limits.items())
        p99 = "n/a" if self.p99_ms is None else f"{self.p99_ms:.2f} ms"
        return (f"time scale auto: {self.scale:g} (one hop p99 {p99} wall, "
                f"{100 * self.miss_fraction:.2f} % beyond {SLACK_MARGIN:g} x half a tick "
                f"{self.slack_ms:.2f} ms; smallest delay {self.tau_min_s:.3g} s, smallest mean "
                f"{self.mean_delay_min_s:.3g} s; limits: {lim})")


def link_delays(links, duration: float, points: int = 4001) -> tuple[float, float]:
    """``(smallest delay, smallest mean delay)`` over the links' profiles on ``[0, duration]``."""
    st = delay_stats(links, max(duration, 1e-3), points).values()
    return (max(min((lo for lo, _ in st), default=0.0), 0.0),
            max(min((m for _, m in st), default=0.0), 0.0))


def choose_time_scale(latency_ms: np.ndarray, tick_hz: float, tau_min_s: float,
                      mean_delay_min_s: float, *, max_scale: float = AUTO_MAX_SCALE,
                      budget: float = DELIVERY_BUDGET) -> ScaleChoice:
    """The largest time scale the measured hop latencies hold (see the module docstring)."""
    lat = np.asarray(latency_ms, dtype=float)
    slack = 1e3 / (2.0 * tick_hz)
    limits = {"max": max_scale}
    if lat.size == 0:
        return ScaleChoice(1.0, None, None, slack, 1.0, mean_delay_min_s, tau_min_s,
                           {"no probe received": 1.0})
    p50, p99 = float(np.percentile(lat, 50)), float(np.percentile(lat, 99))
    f = float(np.mean(lat > SLACK_MARGIN * slack))
    if f > 0:
        limits["deliveries"] = budget * mean_delay_min_s * tick_hz / (2.0 * f)
    if tau_min_s > 0 and p99 > 0:
        limits["smallest delay"] = tau_min_s / (TAU_MARGIN * p99 * 1e-3)
    s = max(1.0, min(max_scale, math.floor(min(limits.values()))))
    return ScaleChoice(float(s), p50, p99, slack, f, mean_delay_min_s, tau_min_s, limits)


def run_probe(pub_bus, sub_bus, run_id: str, keys: int, publish_hz: float,
              seconds: float, payload_bytes: int = 120) -> ProbeResult:
    """Publish ``keys`` messages every ``1 / publish_hz`` s on ``pub_bus`` for ``seconds``;
    receive them on ``sub_bus`` (another session of the same router) and time each hop."""
    from mascore import wire

    lat = array("q")
    lock = threading.Lock()
    got = [0]

    def on(key: str, payload: bytes) -> None:
        now = time.time_ns()
        if len(payload) < _HEAD.size:
            return
        (sent,) = _HEAD.unpack_from(payload)
        with lock:
            lat.append(now - sent)
            got[0] += 1

    sub = sub_bus.subscribe(wire.probe_expr(run_id), on)
    pubs = [pub_bus.declare_publisher(wire.probe_key(run_id, n)) for n in range(keys)]
    pad = b"\0" * max(0, payload_bytes - _HEAD.size)
    time.sleep(0.3)                     # routes are set up before the first put
    period = 1e9 / publish_hz
    t0 = time.time_ns()
    n = 0
    sent = 0
    while True:
        n += 1
        nxt = t0 + int(n * period)
        if nxt - t0 > seconds * 1e9:
            break
        left = nxt - time.time_ns()
        if left > 0:
            time.sleep(left * 1e-9)
        for p in pubs:
            p.put(_HEAD.pack(time.time_ns()) + pad)
            sent += 1
    time.sleep(0.2)                     # the last ones in flight
    sub.close()
    with lock:
        a = np.frombuffer(lat, dtype=np.int64).astype(float) / 1e6
        received = got[0]
    return ProbeResult(a, sent, received, seconds)


def main(scenario: str, run_id: str, connect, *, tls_dir: str | None = None,
         identity: str | None = None, seconds: float = 2.0, out=None) -> int:
    """Probe the router at ``connect`` and print the chosen scale (last line: the number)."""
    import sys

    from scenario import load_scenario
    from mascore.bus import open_bus
    from mascore.errors import ConfigError
    from mascore.security import PROBE, security_options

    out = out or sys.stdout
    if not (math.isfinite(seconds) and 0.2 <= seconds <= 60):
        raise ConfigError(f"--seconds: expected 0.2 .. 60, got {seconds!r}")
    scn = load_scenario(scenario)
    rt = scn.runtime
    sec = security_options(tls_dir, identity, PROBE)
    with open_bus(connect, security=sec) as pub, open_bus(connect, security=sec) as sub:
        res = run_probe(pub, sub, run_id, len(scn.ids) + 1, rt.publish_hz, seconds)
    tau_min, mean_min = link_delays(scn.links, rt.duration)
    choice = choose_time_scale(res.latency_ms, rt.tick_hz, tau_min, mean_min)
    print(f"probe: {res.received} of {res.sent} messages through the router in "
          f"{res.seconds:g} s", file=sys.stderr)
    print(choice.line(), file=sys.stderr)
    out.write(f"{choice.scale:g}\n")
    return 0
