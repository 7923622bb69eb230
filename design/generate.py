"""Generated scenarios: N followers of the paper's plant types on a random digraph.

:func:`generate` builds the scenario document (the mapping a scenario TOML file
parses to, :func:`scenario.parse_scenario`) and :func:`scenario_toml`
writes it; ``design generate`` is the command line.  Everything is drawn from
one ``numpy`` generator seeded with ``seed``: the same parameters give the same
file, byte for byte.

What is generated, from ``deploy/scenarios/paper_a.toml``:

* the paper's leader (a) (``A0 = [[0, 1], [0, -1]]``, ``C0 = I``, ``x0 = [1, 0.8]``);
* follower ``i`` of plant type ``(i - 1) % K`` of :data:`PLANT_TYPES` (platoon 3-state,
  planar double integrator 4-state, the Caltech vehicle 6-state with the sign
  correction), its initial state uniform in ``[-X0_RANGE, X0_RANGE]``, no disturbance;
* the graph: a random tree rooted at the leader (the followers in a random order,
  each one's parent drawn from the leader and the followers before it), then extra
  edges drawn uniformly from the missing ones until there are ``round(degree * N)``
  (the mean in-degree); every weight 1;
* the delays, the paper's family: every communication link ``sin``, offset 6, amplitude
  uniform in [1, 5], omega uniform in [0.1, 2]; every input link ``sin`` or ``cos``,
  offset 0.5, amplitude uniform in [0.1, 0.4], omega 0.5 or 0.1 (at most 0.9 s and
  rate 0.2: within the design's ``tau_bar = 0.9``, ``tau_hat = 0.8``);
  ``semantics = "paper"``;
* the paper's ``[design]`` and ``[observer]``; ``[runtime]`` with the given duration,
  rates, and phases at 0, 1/4, 1/2 and all of the duration (the paper's 0, 100, 200,
  400 at 400 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.exceptions import ConfigError
from mascore import validators as val
from scenario import toml

__all__ = ["GenerateParams", "PLANT_TYPES", "LEADER", "generate", "random_digraph",
           "scenario_toml", "X0_RANGE"]

#: The paper's leader (a): marginally stable.
LEADER = {"A": [[0.0, 1.0], [0.0, -1.0]], "C": [[1.0, 0.0], [0.0, 1.0]], "x0": [1.0, 0.8]}

#: The paper's plant types (name, A, B, C), in the order follower types are given.
PLANT_TYPES = (
    ("platoon",
     [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -2.0]],
     [[0.0], [0.0], [2.0]],
     [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    ("double-integrator",
     [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]],
     [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
     [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]),
    ("caltech",
     [[0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
      [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
      [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
      [0.0, 0.0, -0.2003, -0.2003, 0.0, 0.0],
      [0.0, 0.0, 0.2003, 0.0, -0.2003, 0.0],
      [0.0, 0.0, 0.0, 0.0, 0.0, -1.6129]],
     [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.9441, 0.9441], [0.9441, 0.9441],
      [-28.7097, 28.7097]],
     [[1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]]),
)

#: Initial follower states are uniform in [-X0_RANGE, X0_RANGE] (paper_a: -0.6 .. 0.7).
X0_RANGE = 0.8
_OBS = {"offset": 6.0, "amp": (1.0, 5.0), "omega": (0.1, 2.0)}
_ACT = {"offset": 0.5, "amp": (0.1, 0.4), "omega": (0.5, 0.1)}
_DESIGN = {"algorithm": 1, "tau_bar": 0.9, "tau_hat": 0.8, "delta": 0.1, "varepsilon": 0.3,
           "solver": "CLARABEL"}
_OBSERVER = {"epsilon": 0.3}


@dataclass(frozen=True)
class GenerateParams:
    """What :func:`generate` makes.

    Parameters
    ----------
    followers : int
        N in 1 .. 1000.
    types : int
        K in 1 .. min(3, N): follower ``i`` is of type ``(i - 1) % K``.
    seed : int
        Seeds the initial states, the graph and the delays (and the scenario's ``seed``).
    degree : float
        Mean in-degree of the followers, 1 (a tree) .. N (complete).
    duration, tick_hz, publish_hz : float
        ``[runtime]``: scenario seconds, loop and message rates (Hz).
    name : str or None
        The scenario's name (default ``gen-n<N>-k<K>-s<seed>``).
    publication : str
        ``runtime.publication``: ``aligned`` (default) or ``staggered``.
    """

    followers: int
    types: int = 3
    seed: int = 0
    degree: float = 1.5
    duration: float = 400.0
    tick_hz: float = 200.0
    publish_hz: float = 100.0
    name: str | None = None
    publication: str = "aligned"

    def check(self) -> "GenerateParams":
        """Raise :class:`ConfigError` naming the option (``--followers`` ...) if invalid."""
        n = val.integer(self.followers, "--followers", minimum=1, maximum=1000)
        val.integer(self.types, "--types", minimum=1, maximum=min(len(PLANT_TYPES), n))
        val.integer(self.seed, "--seed", minimum=0, maximum=2**63 - 1)
        d = val.number(self.degree, "--degree")
        if not 1.0 <= d <= n:
            raise ConfigError(f"--degree: must be in [1, {n}] (mean in-degree of {n} "
                              f"followers), got {d:g}")
        val.positive(self.duration, "--duration")
        tick = val.positive(self.tick_hz, "--tick-hz")
        pub = val.positive(self.publish_hz, "--publish-hz")
        ratio = tick / pub
        if pub > tick or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"--publish-hz: tick_hz / publish_hz must be an integer >= 1, "
                              f"got {tick:g} / {pub:g}")
        if self.name is not None:
            val.string(self.name, "--name", forbidden="/*\"\\\n")
        if self.publication not in ("aligned", "staggered"):
            raise ConfigError(f"--publication: must be aligned or staggered, "
                              f"got {self.publication!r}")
        return self


def random_digraph(n: int, degree: float, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Edges ``(src, dst)`` on agents 0 (the leader) .. n: a spanning tree rooted at 0,
    then random extra edges up to ``round(degree * n)`` in all (no self-loops, no
    edge into the leader, no duplicates)."""
    order = [int(i) for i in rng.permutation(np.arange(1, n + 1))]
    edges = []
    for k, i in enumerate(order):
        parents = [0, *order[:k]]
        edges.append((parents[int(rng.integers(len(parents)))], i))
    target = min(int(round(degree * n)), n * n)
    have = set(edges)
    missing = [(s, d) for d in range(1, n + 1) for s in range(n + 1) if s != d
               and (s, d) not in have]
    extra = rng.choice(len(missing), size=target - len(edges), replace=False) \
        if target > len(edges) else []
    edges += [missing[int(k)] for k in sorted(extra)]
    return sorted(edges, key=lambda e: (e[1], e[0]))


def _r(x: float, digits: int = 3) -> float:
    return float(round(float(x), digits))


def generate(params: GenerateParams) -> dict:
    """The scenario document (a mapping for :func:`scenario.parse_scenario`).

    Raises
    ------
    ConfigError
        An invalid parameter, named as its command-line option.
    """
    p = params.check()
    rng = np.random.default_rng(p.seed)
    n, k = int(p.followers), int(p.types)
    followers = []
    for i in range(1, n + 1):
        _, A, B, C = PLANT_TYPES[(i - 1) % k]
        x0 = rng.uniform(-X0_RANGE, X0_RANGE, len(A))
        followers.append({"id": i, "A": A, "B": B, "C": C, "x0": [_r(v, 2) for v in x0]})
    edges = random_digraph(n, float(p.degree), rng)
    links = []
    for s, d in edges:
        links.append({"kind": "obs", "src": s, "dst": d, "profile": {
            "kind": "sin", "offset": _OBS["offset"], "amp": _r(rng.uniform(*_OBS["amp"])),
            "omega": _r(rng.uniform(*_OBS["omega"]))}})
    for i in range(1, n + 1):
        links.append({"kind": "act", "src": i, "dst": i, "profile": {
            "kind": str(rng.choice(["sin", "cos"])), "offset": _ACT["offset"],
            "amp": _r(rng.uniform(*_ACT["amp"])), "omega": float(rng.choice(_ACT["omega"]))}})
    dur = float(p.duration)
    return {
        "format": "mas-scenario", "version": 1,
        "name": p.name or f"gen-n{n}-k{k}-s{p.seed}",
        "mode": "heterogeneous", "seed": int(p.seed), "semantics": "paper",
        "leader": LEADER, "followers": followers,
        "graph": {"edges": [{"src": s, "dst": d, "weight": 1.0} for s, d in edges]},
        "links": links,
        "design": dict(_DESIGN), "observer": dict(_OBSERVER),
        "runtime": {"duration": dur, "tick_hz": float(p.tick_hz),
                    "publish_hz": float(p.publish_hz),
                    "phases": [0.0, dur / 4, dur / 2, dur],
                    **({"publication": p.publication} if p.publication != "aligned" else {})},
    }


def scenario_toml(doc: dict, header: str = "") -> str:
    """The document of :func:`generate` as TOML text (``header``: comment lines on top)."""
    return toml.dumps(doc, header)
