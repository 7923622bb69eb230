"""Regenerate every figure and table of docs/reproduction.md: ``python -m agentd.reproduce``.

See docs/reproduction.md for what is reproduced and why.  Everything here is
driven by :func:`agentd.simulate.simulate` (the agents' own model in virtual
time, every link through netem's scheduler) and by the design package
(regulator equations, LMIs of Algorithms 1 and 2, exact delay margins).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: see agentd/cli.py

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Mapping  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "deploy" / "scenarios"

# The paper's printed Algorithm 1 gains at tau_bar = 0.9 (Section "Simulations").
PRINTED_K = {
    1: np.array([[-0.0949, -0.5737, -0.2657]]),
    4: np.array([[-0.0949, -0.5737, -0.2657]]),
    2: np.array([[-0.0953, 0, -0.5383, 0], [0, -0.0953, 0, -0.5383]]),
    3: np.array([[-0.0477, -0.0444, 0.0171, -0.1478, -0.1336, 0.0096],
                 [-0.0444, -0.0477, -0.0171, -0.1336, -0.1478, -0.0096]]),
}


@dataclass(frozen=True)
class AgentLaw:
    """One follower's control law ``u = K1 x + K2 xi`` and where it came from."""

    id: int
    K1: np.ndarray
    K2: np.ndarray
    X: np.ndarray
    U: np.ndarray
    origin: str


@dataclass(frozen=True)
class Laws:
    """Control laws of every follower (what :func:`agentd.model.build_agent` needs)."""

    agents: Mapping[int, AgentLaw]
    origin: str = ""

    def agent(self, i: int) -> AgentLaw:
        return self.agents[i]


def printed_gains(scenario, *, least_squares: bool = False, printed_sign: bool = False) -> Laws:
    """The paper's printed ``K`` with ``(X, U)`` from the regulator equations of ``scenario``.

    ``printed_sign=True`` uses the law as printed in eq. (input_heterogeneous),
    ``u = K1 x - K2 xi`` (see NOTES.md: the derivation needs ``+``); it is
    built here only to show what that sign does.
    """
    from design.regulator import solve_regulator

    out = {}
    for f in scenario.followers:
        K = PRINTED_K[f.id]
        r = solve_regulator(f.A, f.B, f.C, scenario.leader.A, scenario.leader.C,
                            least_squares=least_squares, agent=f.id)
        K2 = r.U - K @ r.X
        out[f.id] = AgentLaw(f.id, K, -K2 if printed_sign else K2, r.X, r.U,
                             "printed K" + (", printed sign" if printed_sign else ""))
    return Laws(out, "paper's printed K" + (" with the printed sign" if printed_sign else ""))
