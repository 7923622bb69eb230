"""Shared test helpers: the paper's printed gains and a constant-delay link driver."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mascore.wire import Envelope

ROOT = Path(__file__).resolve().parents[2]
PAPER_A = ROOT / "deploy" / "scenarios" / "paper_a.toml"
HOMOGENEOUS = ROOT / "deploy" / "scenarios" / "homogeneous.toml"

# Paper, Section "Simulations": Algorithm 1 gains at tau_bar = 0.9 and the
# regulator solutions for leader (a) A0 = [[0, 1], [0, -1]].
K_14 = np.array([[-0.0949, -0.5737, -0.2657]])
K_2 = np.array([[-0.0953, 0, -0.5383, 0], [0, -0.0953, 0, -0.5383]])
K_3 = np.array([[-0.0477, -0.0444, 0.0171, -0.1478, -0.1336, 0.0096],
                [-0.0444, -0.0477, -0.0171, -0.1336, -0.1478, -0.0096]])
X_14 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
U_14 = np.array([[0.0, -0.5]])
X_2 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, -1.0]])
U_2 = np.array([[0.0, -1.0], [0.0, 1.0]])
X_3 = np.array([[1, 0], [0, 1], [0, 3.9925], [0, 1], [0, -1], [0, -3.9925]], float)
U_3 = np.array([[0.0, 0.0426], [0.0, -0.0426]])


@dataclass(frozen=True)
class HandAgentGains:
    id: int
    K1: np.ndarray
    K2: np.ndarray
    X: np.ndarray
    U: np.ndarray
    status: str = "paper"


@dataclass(frozen=True)
class HandGains:
    agents: dict

    def agent(self, i: int) -> HandAgentGains:
        return self.agents[i]


def _g(i, K, X, U):
    return HandAgentGains(i, K, U - K @ X, X, U)


def paper_gains_a() -> HandGains:
    """The paper's printed K (Algorithm 1) with its printed X, U for leader (a)."""
    return HandGains({1: _g(1, K_14, X_14, U_14), 2: _g(2, K_2, X_2, U_2),
                      3: _g(3, K_3, X_3, U_3), 4: _g(4, K_14, X_14, U_14)})


def homogeneous_gains(K=K_14, ids=(1, 2, 3, 4)) -> HandGains:
    n = K.shape[1]
    return HandGains({i: _g(i, K, np.eye(n), np.zeros((K.shape[0], n))) for i in ids})


def env(kind: str, src: int, t: float, x, run: str = "test", seq: int = 0) -> Envelope:
    return Envelope(run=run, kind=kind, src=src, seq=seq, t_ns=int(round(t * 1e9)),
                    x=tuple(float(v) for v in np.ravel(x)))


def run_constant_delay(agents: dict, delays: dict, ticks: int, dt: float, record=None):
    """Drive agents on one tick grid with constant per-link delays.

    ``delays[(kind, src, dst)]`` in scenario seconds; a message sent at tick
    time ``t_s`` is delivered at the first tick ``t >= t_s + tau``.  Returns
    the final states.  ``record(k, t, states)`` is called after every tick.
    """
    states = {i: a.initial_state() for i, a in agents.items()}
    pending: list[tuple[float, int, Envelope]] = []
    seq = 0
    for k in range(ticks):
        t = k * dt
        due = [p for p in pending if p[0] <= t + 1e-9 * dt]
        pending = [p for p in pending if p[0] > t + 1e-9 * dt]
        for i, a in agents.items():
            inbox = [e for (_, dst, e) in due if dst == i]
            states[i], out = a.step(t, states[i], inbox)
            for ob in out:
                for (kind, src, dst), tau in delays.items():
                    if kind == ob.kind and src == i and dst in agents:
                        seq += 1
                        pending.append((t + tau, dst, env(kind, src, t, ob.x, seq=seq)))
        if record is not None:
            record(k, t, states)
    return states


def paper_gains_record(scenario, hand: HandGains | None = None):
    """The printed gains as a :class:`design.gains.Gains` (status UNCERTIFIED: not
    re-certified here) for ``scenario`` (leader (a))."""
    from design.gains import AgentGains, Gains

    hand = hand or paper_gains_a()
    agents = []
    for f in scenario.followers:
        h = hand.agent(f.id)
        agents.append(AgentGains(id=f.id, plant_key=f.plant_key, A=f.A, B=f.B, K1=h.K1,
                                 K2=h.K2, X=h.X, U=h.U, status="UNCERTIFIED"))
    return Gains(scenario_name=scenario.name, scenario_hash=scenario.hash, mode=scenario.mode,
                 design={"source": "paper, Section Simulations (printed K, X, U)"},
                 agents=tuple(agents))


def stop_all(procs, grace: float = 10.0) -> None:
    """SIGTERM every process still running, wait ``grace`` seconds each, then SIGKILL."""
    import subprocess

    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def agent_wiring(scenario, run: str, dt: float, time_scale: float = 1.0):
    """The wiring of ``scenario`` for a runtime ticking every ``dt`` scenario seconds."""
    from netem.wiring import build_wiring, time_grid

    tick_hz = time_scale / dt
    return build_wiring(run, scenario.links, time_grid(tick_hz, tick_hz, time_scale))


class FakeWall:
    """A wall clock that only moves when slept on or when a tick 'costs' time."""

    def __init__(self, ns: int) -> None:
        self.ns = ns

    def __call__(self) -> int:
        return self.ns

    def sleep(self, s: float) -> None:
        self.ns += int(round(s * 1e9))
