"""What netem reads from a scenario file: its name, seed, ``[[links]]`` and ``[runtime]`` rates.

netem never imports the design package; it reads the scenario TOML itself and
looks only at the keys it needs, leaving the rest (plants, graph, design) to
their owners.  Every problem is one :class:`~mascore.errors.ConfigError` line.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Any

from mascore import validators as val
from mascore.errors import ConfigError
from mascore.files import read_document
from scenario.faults import Fault, check_faults, parse_faults
from scenario.links import DEFAULT_RATE_HZ, SEMANTICS, LinkSpec, parse_links

__all__ = ["NetemConfig", "load_config", "parse_config", "parse_shard", "shard_links"]

#: Horizon over which profiles are checked for negative values when ``[runtime]``
#: has no ``duration`` (the scenario format's default duration).
DEFAULT_HORIZON = 400.0


@dataclass(frozen=True)
class NetemConfig:
    """netem's view of a scenario.

    Attributes
    ----------
    name : str
    seed : int
    links : tuple of LinkSpec
        Every link of the scenario (all shards).
    publish_hz : float
        Messages per second per link (``[runtime].publish_hz``, wall clock),
        used to size the default queue limits.
    tick_hz : float
        The agents' loop rate (``[runtime].tick_hz``); with ``publish_hz`` and
        the time scale it sets the release grid of ``paper`` links
        (:func:`netem.wiring.time_grid`, as the agents' publication grid).
    duration : float or None
        Scenario seconds (``[runtime].duration``), the horizon of the delay bounds.
    faults : tuple of scenario.faults.Fault
        The scenario's ``[[faults]]``, checked against its links (a partition's
        links filled in); netem applies the network ones (docs/faults.md).
    source : pathlib.Path or None
    """

    name: str
    seed: int
    links: tuple[LinkSpec, ...]
    publish_hz: float = DEFAULT_RATE_HZ
    tick_hz: float = 200.0
    duration: float | None = None
    faults: tuple[Fault, ...] = ()
    source: pathlib.Path | None = None


def parse_config(data: dict[str, Any], *, base_dir: pathlib.Path | None = None,
                 source: pathlib.Path | None = None) -> NetemConfig:
    """Build a :class:`NetemConfig` from a parsed scenario mapping."""
    name = val.string(data.get("name", source.stem if source else "scenario"), "name")
    seed = val.key(data, "seed", "", val.integer, default=0)
    if "links" not in data:
        raise ConfigError("links: required (one [[links]] table per delayed link)")
    semantics = val.key(data, "semantics", "", val.choice, SEMANTICS, default="network")
    rt = val.table(data.get("runtime", {}), "runtime")
    publish_hz = val.key(rt, "publish_hz", "runtime", val.positive, default=DEFAULT_RATE_HZ)
    tick_hz = val.key(rt, "tick_hz", "runtime", val.positive, default=200.0)
    duration = val.key(rt, "duration", "runtime", val.positive, default=None)
    links = parse_links(data["links"], base_dir=base_dir, seed=seed,
                        horizon=duration if duration is not None else DEFAULT_HORIZON,
                        default_semantics=semantics)
    if not links:
        raise ConfigError("links: at least one [[links]] table is needed")
    agents = {0} | {lk.src for lk in links} | {lk.dst for lk in links}
    faults = check_faults(parse_faults(data.get("faults", []), base_dir=base_dir),
                          [lk.name for lk in links], agents)
    return NetemConfig(name=name, seed=seed, links=links, publish_hz=publish_hz,
                       tick_hz=tick_hz, duration=duration, faults=faults, source=source)


def load_config(path: str | pathlib.Path) -> NetemConfig:
    """Read a scenario file; raise :class:`ConfigError` (one line) when it is unusable."""
    p = pathlib.Path(path)
    data = read_document(p, "toml", "scenario")
    return parse_config(data, base_dir=p.resolve().parent, source=p)


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` -> ``(K, N)`` with ``0 <= K < N``."""
    try:
        k_s, n_s = text.split("/")
        k, n = int(k_s), int(n_s)
    except ValueError:
        raise ConfigError(f"--shard: expected K/N such as 0/2, got {text!r}") from None
    if n < 1 or not 0 <= k < n:
        raise ConfigError(f"--shard: need 0 <= K < N, got {text!r}")
    return k, n


def shard_links(links: tuple[LinkSpec, ...], shard: tuple[int, int]) -> tuple[LinkSpec, ...]:
    """The links that shard ``(K, N)`` serves: those whose receiver ``dst % N == K``.

    Sharding by receiver keeps every link into one agent in one process, so
    one agent's inputs are timed by one clock and one release thread.
    """
    k, n = shard
    return tuple(l for l in links if l.dst % n == k)
