"""The footprint bench's independent subscriber: delivered-delay error of every link."""

from __future__ import annotations

import threading
import time

import numpy as np


class DelaySubscriber:
    """Subscribes to every delayed key of a run and records, per message, the receive
    time minus the time it was due (wall ms).

    The due time comes from the link's profile and semantics alone (never from the
    proxy): ``network``, ``t_send + tau(t_send)``; ``paper``, the latest instant ``g``
    of the release grid (the publication period ``P``) at or before the arrival at
    which the sample was the one due, ``t_send`` in ``(g - tau(g) - P, g - tau(g)]``
    (a sample delivered again where ``t - tau(t)`` runs backwards is due again).  A
    paper-link sample due at no grid instant of the last second is counted as
    ``wrong``.  ``messages`` counts the Zenoh messages received (what netem sent on
    the link keys: one bundle per receiver per release instant on ``paper`` links),
    ``samples`` the deliveries they carried.
    """

    def __init__(self, scenario_path: str, run_id: str, epoch_ns: int, scale: float,
                 connect: str, security=None) -> None:
        from scenario import load_scenario
        from mascore import wire
        from mascore.bus import ZenohBus

        from netem.wiring import time_grid

        scn = load_scenario(scenario_path)
        self.links = {(lk.kind, lk.src, lk.dst): lk for lk in scn.links}
        g = time_grid(scn.runtime.tick_hz, scn.runtime.publish_hz, scale)
        self.grid_ns, self.grid_offset_ns = g.release_ns, g.release_offset_ns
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
            self.wrong = 0
            self.messages = 0
            self.samples = 0

    def _due_s(self, lk, t_send: float, t_recv: float) -> float | None:
        semantics = getattr(lk, "semantics", "network")
        if semantics == "paper":
            tau = lk.profile.tau
            p, off = self.grid_ns * 1e-9, self.grid_offset_ns * 1e-9
            g = ((t_recv - off) // p) * p + off
            for _ in range(int(1.0 / p) + 2):
                due = g - tau(g)
                if due - p - 1e-9 < t_send <= due + 1e-9:
                    return g
                g -= p
            return None
        return t_send + lk.profile.tau(t_send)

    def _on(self, key: str, payload: bytes) -> None:
        now_ns = time.time_ns()
        t_recv = (now_ns - self.epoch_ns) * self.scale * 1e-9
        try:
            items = self._wire.deliveries(key, payload)
        except self._wire.WireError:
            with self._lock:
                self.bad += 1
                self.messages += 1
            return
        errs = []
        for kind, src, dst, item in items:
            try:
                env = self._wire.decode(item, run=self.run_id)
                lk = self.links[(kind, src, dst)]
            except (self._wire.WireError, KeyError):
                with self._lock:
                    self.bad += 1
                continue
            due = self._due_s(lk, env.t_ns * 1e-9, t_recv)
            if due is None:
                with self._lock:
                    self.wrong += 1
                continue
            errs.append((t_recv - due) / self.scale * 1e3)
        with self._lock:
            self.errors_ms.extend(errs)
            self.messages += 1
            self.samples += len(items)

    def snapshot(self) -> dict:
        with self._lock:
            e = np.asarray(self.errors_ms, dtype=float)
            bad, wrong = self.bad, self.wrong
            counts = {"messages": self.messages, "samples": self.samples}
        if e.size == 0:
            return {"count": 0, "p50_ms": float("nan"), "p99_ms": float("nan"),
                    "max_ms": float("nan"), "early": 0, "undecodable": bad, "wrong": wrong,
                    **counts}
        return {"count": int(e.size), "p50_ms": float(np.percentile(e, 50)),
                "p99_ms": float(np.percentile(e, 99)), "max_ms": float(e.max()),
                "early": int(np.sum(e < -0.5)), "undecodable": bad, "wrong": wrong, **counts}

    def close(self) -> None:
        self.bus.close()
