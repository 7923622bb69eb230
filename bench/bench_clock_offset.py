"""How much clock disagreement between hosts the loop tolerates, from the dynamics.

A receiver measures a sample's age as (its clock) - (the sender's timestamp).
With the receiver's clock ahead of the sender's by ``delta`` the age reads
``tau + delta``, and the observer's prediction ``e^{A0 age} xi_j(t - tau)``
of the leader's state is off by ``(e^{A0 delta} - I) x0(t)`` once the
observers have converged (``xi_j = x0``).  That is an input to the observer
error dynamics, so the steady-state observer and tracking errors are of the
same order: to first order ``delta * |A0 x0(t)|``, the distance the leader
moves in ``delta``.

This script prints, for every scenario, the prediction error along the
leader's trajectory over the second half of the run for a few offsets, and
the offset at which it reaches 1e-3 and 1e-2 (the tracking level the tests
call converged).  Offsets are in scenario seconds: at time scale ``s`` a
wall-clock offset ``d`` is ``s * d`` scenario seconds.

    .venv/bin/python bench/bench_clock_offset.py [SCENARIO ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
OFFSETS = (1e-3, 1e-2, 1e-1, 1.0)


def prediction_error(A0: np.ndarray, x0: np.ndarray, t: np.ndarray, delta: float) -> np.ndarray:
    """``|(e^{A0 delta} - I) x0(t)|`` at the times ``t`` (x0(t) = e^{A0 t} x0)."""
    E = expm(A0 * delta) - np.eye(A0.shape[0])
    return np.linalg.norm(leader_states(A0, x0, t) @ E.T, axis=1)


_CACHE: dict = {}


def leader_states(A0: np.ndarray, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rows ``x0(t_k) = e^{A0 t_k} x0`` (cached per scenario)."""
    key = (A0.tobytes(), x0.tobytes(), t.tobytes())
    if key not in _CACHE:
        _CACHE[key] = np.array([expm(A0 * tk) @ x0 for tk in t])
    return _CACHE[key]


def tolerated(A0, x0, t, level: float) -> float:
    """Largest offset whose worst prediction error over ``t`` stays below ``level``."""
    lo, hi = 0.0, 10.0
    if prediction_error(A0, x0, t, hi).max() <= level:
        return float("inf")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if prediction_error(A0, x0, t, mid).max() <= level:
            lo = mid
        else:
            hi = mid
    return lo


def main(paths: list[str]) -> int:
    paths = paths or sorted(str(p) for p in (REPO / "deploy" / "scenarios").glob("*.toml"))
    print("offset -> worst |(e^{A0 d} - I) x0(t)| over t in [T/2, T] (scenario seconds)")
    head = "scenario        " + "".join(f"  d={d:<8g}" for d in OFFSETS) + "  d(1e-3)   d(1e-2)"
    print(head)
    for p in paths:
        s = load_scenario(p)
        A0, x0 = s.leader.A, s.leader.x0
        T = s.runtime.duration
        t = np.linspace(T / 2, T, 201)
        errs = [prediction_error(A0, x0, t, d).max() for d in OFFSETS]
        tol3, tol2 = tolerated(A0, x0, t, 1e-3), tolerated(A0, x0, t, 1e-2)
        print(f"{s.name:<16}" + "".join(f"  {e:<10.3g}" for e in errs)
              + f"  {tol3:<9.3g}  {tol2:<9.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
