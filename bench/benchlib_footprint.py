"""The footprint bench's independent subscriber: delivered-delay error of every link."""

from __future__ import annotations

import threading
import time

import numpy as np


class DelaySubscriber:
    """Subscribes to every delayed key of a run and records, per message, the receive
    time minus the time it was due (wall ms).

    The due time comes from the link's profile and semantics alone (never from the
    proxy): ``network``, ``t_send + tau(t_send)``; ``paper``, the first ``t`` with
    ``t - tau(t) >= t_send``.
    """

    def __init__(self, scenario_path: str, run_id: str, epoch_ns: int, scale: float,
                 connect: str, security=None) -> None:
        from design.scenario import load_scenario
        from mascore import wire
        from mascore.bus import ZenohBus

        scn = load_scenario(scenario_path)
        self.links = {(lk.kind, lk.src, lk.dst): lk for lk in scn.links}
        self.epoch_ns, self.scale, self.run_id = epoch_ns, scale, run_id
        self._lock = threading.Lock()
        self.reset()
        self.bus = ZenohBus(connect=(connect,), security=security)
        self._wire = wire
        self.bus.subscribe(wire.link_expr(run_id), self._on)

    def reset(self) -> None:
        with getattr(self, "_lock", threading.Lock()):
            self.errors_ms: list[float] = []
            self.bad = 0

    def _due_s(self, lk, t_send: float) -> float:
        semantics = getattr(lk, "semantics", "network")
        if semantics == "paper":
            # first t >= t_send with t - tau(t) >= t_send (tau >= 0): scan, then bisect
            tau = lk.profile.tau
            lo = t_send
            step = 0.01
            hi = t_send + step
            while hi - tau(hi) < t_send:
                lo, hi = hi, hi + step
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if mid - tau(mid) >= t_send:
                    hi = mid
                else:
                    lo = mid
            return hi
        return t_send + lk.profile.tau(t_send)

    def _on(self, key: str, payload: bytes) -> None:
        now_ns = time.time_ns()
        try:
            parts = key.split("/")
            kind, src, dst = parts[3], int(parts[4]), int(parts[5])
            env = self._wire.decode(payload, run=self.run_id)
            lk = self.links[(kind, src, dst)]
        except Exception:
            with self._lock:
                self.bad += 1
            return
        t_recv = (now_ns - self.epoch_ns) * self.scale * 1e-9
        err_ms = (t_recv - self._due_s(lk, env.t_ns * 1e-9)) / self.scale * 1e3
        with self._lock:
            self.errors_ms.append(err_ms)

    def snapshot(self) -> dict:
        with self._lock:
            e = np.asarray(self.errors_ms, dtype=float)
            bad = self.bad
        if e.size == 0:
            return {"count": 0, "p50_ms": float("nan"), "p99_ms": float("nan"),
                    "max_ms": float("nan"), "early": 0, "undecodable": bad}
        return {"count": int(e.size), "p50_ms": float(np.percentile(e, 50)),
                "p99_ms": float(np.percentile(e, 99)), "max_ms": float(e.max()),
                "early": int(np.sum(e < -0.5)), "undecodable": bad}

    def close(self) -> None:
        self.bus.close()
