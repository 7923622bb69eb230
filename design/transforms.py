"""Scenario transforms: a :class:`scenario.Scenario` with one aspect changed (pure).

Used by the offline simulation's command line, the margin bisection
(:mod:`agentd.sweep`) and the reproduction (``bench/reproduce.py``).  Each
returns a new scenario; the argument is never modified.  Bad arguments raise
:class:`mascore.errors.ConfigError` naming the argument.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

from mascore.errors import ConfigError
from scenario.links import derive_seed
from scenario.profiles import Constant, Sinusoid

__all__ = ["with_input_delay", "without_disturbances", "with_ordering", "with_seed"]


def with_input_delay(scenario, tau_u: float | Mapping[int, float]):
    """Set the mean input delay ``tau_u`` of the ``act`` links (paper: ``tau_u_i = tau_u + ...``).

    A sinusoidal act profile keeps its amplitude and frequency and gets
    ``offset = tau_u``; a constant profile becomes ``tau_u``.  ``tau_u`` is a
    number (every follower) or ``{follower id: tau_u}`` (those followers).
    Delays are clipped at 0 by netem, so ``tau_u`` below a profile's
    amplitude clips the low part of the sinusoid.

    Parameters
    ----------
    scenario : scenario.Scenario
    tau_u : float or mapping of int to float
        Scenario seconds, >= 0.

    Returns
    -------
    scenario.Scenario

    Raises
    ------
    mascore.errors.ConfigError
        A negative or non-finite ``tau_u``, or an act profile that is neither
        constant nor sinusoidal.
    """
    if isinstance(tau_u, Mapping):
        per = {int(k): float(v) for k, v in tau_u.items()}
    else:
        per = {i: float(tau_u) for i in scenario.ids}
    links = []
    for lk in scenario.links:
        if lk.kind == "act" and lk.src in per:
            v = per[lk.src]
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"tau_u[{lk.src}]: must be a non-negative number, got {v!r}")
            p = lk.profile
            if isinstance(p, Sinusoid):
                p = dataclasses.replace(p, offset=v)
            elif isinstance(p, Constant):
                p = Constant(v)
            else:
                raise ConfigError(f"links act/{lk.src}/{lk.src}.profile: only constant and sin/cos "
                                  f"profiles can be shifted, got {p.kind!r}")
            lk = lk.replace(profile=p)
        links.append(lk)
    return scenario.replace(links=tuple(links))


def without_disturbances(scenario):
    """The scenario with every follower's disturbance removed.

    Parameters
    ----------
    scenario : scenario.Scenario

    Returns
    -------
    scenario.Scenario
    """
    return scenario.replace(followers=tuple(dataclasses.replace(f, disturbance=None)
                                            for f in scenario.followers))


def with_ordering(scenario, ordering: str):
    """Every link with ordering policy ``ordering``.

    Parameters
    ----------
    scenario : scenario.Scenario
    ordering : str
        ``exact`` or ``fifo`` (else :class:`mascore.errors.ConfigError`).

    Returns
    -------
    scenario.Scenario
    """
    if ordering not in ("exact", "fifo"):
        raise ConfigError(f"ordering: must be exact or fifo, got {ordering!r}")
    return scenario.replace(links=tuple(lk.replace(ordering=ordering) for lk in scenario.links))


def with_semantics(scenario, semantics: str):
    """``scenario`` with every link's delay semantics set to ``semantics``.

    Parameters
    ----------
    scenario : scenario.Scenario
    semantics : {"paper", "network"}

    Returns
    -------
    scenario.Scenario
    """
    from scenario.links import SEMANTICS, check_semantics

    if semantics not in SEMANTICS:
        raise ConfigError(f"semantics: must be one of {', '.join(SEMANTICS)}, got {semantics!r}")
    links = tuple(lk.replace(semantics=semantics) for lk in scenario.links)
    for k, lk in enumerate(links):
        check_semantics(lk, f"links[{k}]")
    return scenario.replace(links=links)


def with_seed(scenario, seed: int):
    """The scenario with seed ``seed``; links whose seed was derived from the old one re-derive it.

    Links with an explicit seed in the file keep it.

    Parameters
    ----------
    scenario : scenario.Scenario
    seed : int
        The new scenario seed (else :class:`mascore.errors.ConfigError`).

    Returns
    -------
    scenario.Scenario
    """
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"seed: must be an integer, got {seed!r}")
    links = []
    for lk in scenario.links:
        if lk.seed == derive_seed(scenario.seed, lk.name):
            lk = lk.replace(seed=derive_seed(seed, lk.name))
        links.append(lk)
    return scenario.replace(seed=seed, links=tuple(links))
