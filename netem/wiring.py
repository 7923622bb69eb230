"""One wiring for every driver: the time grid, the link routes and the keys, computed once.

Every driver of a run (the offline simulation, the agent daemon, the delay
proxy) needs the same three things, and each used to build them on its own:

* the **time grid**: scenario nanoseconds per tick (an integer, so that every
  driver's tick ``k`` is at exactly ``k * dt_ns``) and the ticks between
  publications (``publish_every``);
* the **routes**: which raw key (what a sender publishes) feeds which link
  (netem's delayed copy), and so which link keys each agent subscribes to;
* the **keys** of :mod:`mascore.wire` for all of it.

:func:`build_wiring` computes them once from the scenario's links, as Drake's
``DiagramBuilder`` connects a diagram once before it runs; :class:`Wiring`
is the frozen result, which the drivers only read.

Why here: the routes are made of the scenario's links (:class:`scenario.links.LinkSpec`),
and the proxy, which must use them, may not import ``agentd`` (the layering of
``tests/test_layers.py``); ``mascore`` may not import ``netem``.  This module
imports only :mod:`mascore.wire` and :mod:`scenario.links` (no I/O, no transport),
so ``netem``, ``agentd`` and ``design`` can all use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping

from mascore import validators, wire
from mascore.errors import ConfigError

__all__ = ["TimeGrid", "Route", "Wiring", "time_grid", "publish_every", "build_wiring"]


def publish_every(tick_hz: float, publish_hz: float) -> int:
    """Ticks between publications: ``round(tick_hz / publish_hz)``, at least 1."""
    return max(1, int(round(tick_hz / publish_hz)))


@dataclass(frozen=True)
class TimeGrid:
    """The tick grid shared by every agent of a run (build it with :func:`time_grid`).

    Attributes
    ----------
    tick_hz, publish_hz : float
        Loop and publication rates (wall clock).
    time_scale : float
        Scenario seconds per wall second.
    dt_ns : int
        Scenario nanoseconds per tick, ``round(time_scale / tick_hz * 1e9)``.
    publish_every : int
        Ticks between publications.
    """

    tick_hz: float
    publish_hz: float
    time_scale: float
    dt_ns: int
    publish_every: int

    @property
    def dt(self) -> float:
        """Scenario seconds per tick (``dt_ns * 1e-9``: what the models are given)."""
        return self.dt_ns * 1e-9

    @property
    def release_ns(self) -> int:
        """The release grid of ``paper`` links: the publication period (scenario ns)."""
        return self.publish_every * self.dt_ns

    @property
    def release_offset_ns(self) -> int:
        """Where the release grid sits: half a tick after each publication tick, so
        that a release reaches its receiver by the next tick, live as offline."""
        return self.dt_ns // 2

    def t_ns(self, k: int) -> int:
        """Scenario time of tick ``k`` (ns)."""
        return k * self.dt_ns

    def ticks(self, duration: float) -> int:
        """Ticks in ``[0, duration]`` scenario seconds, tick 0 included."""
        return int(math.floor(duration * 1e9 / self.dt_ns + 1e-9)) + 1


def time_grid(tick_hz: float, publish_hz: float, time_scale: float = 1.0) -> TimeGrid:
    """The :class:`TimeGrid` of these rates.

    Raises
    ------
    ConfigError
        One line naming the field: a rate that is not positive, a publication
        rate above the tick rate, a time scale below 1.
    """
    tick_hz = validators.positive(tick_hz, "tick_hz")
    publish_hz = validators.positive(publish_hz, "publish_hz")
    time_scale = validators.time_scale(time_scale, "time_scale")
    if publish_hz > tick_hz:
        raise ConfigError(f"publish_hz: {publish_hz} exceeds the tick rate {tick_hz}")
    dt_ns = int(round(time_scale / tick_hz * 1e9))
    if dt_ns < 1:
        raise ConfigError(f"tick_hz: {tick_hz} makes a tick shorter than 1 ns")
    return TimeGrid(tick_hz, publish_hz, time_scale, dt_ns, publish_every(tick_hz, publish_hz))


@dataclass(frozen=True)
class Route:
    """One link of the scenario, with its keys.

    Attributes
    ----------
    link : str
        The link's name, ``kind/src/dst``.
    kind : str
        ``obs`` or ``act``.
    src, dst : int
        Sender and receiver.
    raw_key : str
        What the sender publishes (the proxy's input).
    link_key : str
        The delayed copy the proxy publishes and the receiver subscribes to.
    """

    link: str
    kind: str
    src: int
    dst: int
    raw_key: str
    link_key: str


@dataclass(frozen=True)
class Wiring:
    """Who sends what to whom in one run (build it with :func:`build_wiring`).

    Attributes
    ----------
    run_id : str
        The run id (part of every key).
    routes : tuple of Route
        One per link, in the scenario's order.
    grid : TimeGrid or None
        The agents' tick grid (None for the proxy, which has none).
    fanout : mapping
        ``(kind, src) -> routes`` fed by that sender's raw key.
    """

    run_id: str
    routes: tuple[Route, ...]
    grid: TimeGrid | None = None
    fanout: Mapping[tuple[str, int], tuple[Route, ...]] = field(default_factory=dict,
                                                                  compare=False)

    def route(self, link: str) -> Route:
        """The route of the link named ``kind/src/dst`` (KeyError if none)."""
        for r in self.routes:
            if r.link == link:
                return r
        raise KeyError(link)

    def in_links(self, agent: int) -> tuple[Route, ...]:
        """The routes into ``agent``: the link keys it subscribes to, with kind and sender."""
        return tuple(r for r in self.routes if r.dst == agent)

    def out_keys(self, agent: int) -> tuple[str, ...]:
        """What ``agent`` publishes: its period bundle ``raw/out`` (obs, and a follower's
        act, of one tick in one message) and ``tel``."""
        return (wire.out_key(self.run_id, agent), wire.tel_key(self.run_id, agent))

    def out_key(self, kind: str, agent: int) -> str:
        """The key ``agent`` publishes ``kind`` (obs, act or tel) on: obs and act travel
        in its period bundle."""
        return wire.tel_key(self.run_id, agent) if kind == "tel" else \
            wire.out_key(self.run_id, agent)

    def senders(self, agent: int) -> dict[int, int]:
        """The senders ``agent`` accepts messages from (a :func:`mascore.wire.decode` ``senders``)."""
        return {r.src: 1 for r in self.in_links(agent)}

    def raw_subscriptions(self, every_sender: bool) -> tuple[str, ...]:
        """The proxy's subscriptions: ``raw/<kind>/*`` per kind and the period bundles'
        ``raw/out/*`` (``every_sender``, so that malformed keys are counted), else the
        raw keys and the bundle key of each routed sender."""
        run = self.run_id
        if every_sender:
            kinds = sorted({r.kind for r in self.routes} | {wire.OUT})
            return tuple(wire.raw_expr(run, k) for k in kinds)
        singles = tuple(wire.raw_key(run, k, s) for k, s in sorted(self.fanout))
        return singles + tuple(wire.out_key(run, s) for s in sorted({s for _, s in self.fanout}))


def build_wiring(run_id: str, links: Iterable, grid: TimeGrid | None = None) -> Wiring:
    """Compute the routes and keys of ``links`` once.

    Parameters
    ----------
    run_id : str
        The run id.
    links : iterable of scenario.links.LinkSpec
        The links (all of the scenario's, or one proxy shard's); anything with
        ``name``, ``kind``, ``src`` and ``dst``.
    grid : TimeGrid, optional
        The tick grid (:func:`time_grid`) of the agents' drivers.
    """
    routes = tuple(Route(l.name, l.kind, int(l.src), int(l.dst),
                         wire.raw_key(run_id, l.kind, l.src),
                         wire.link_key(run_id, l.kind, l.src, l.dst)) for l in links)
    fan: dict[tuple[str, int], list[Route]] = {}
    for r in routes:
        fan.setdefault((r.kind, r.src), []).append(r)
    return Wiring(run_id, routes, grid, {k: tuple(v) for k, v in fan.items()})
