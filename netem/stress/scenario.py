"""The scenario file ``netem stress`` writes for its proxies: ``links`` links ``obs/k/k+1``."""

from __future__ import annotations

from scenario import toml
from scenario.profiles import Profile

__all__ = ["scenario_toml"]


def _absolute_traces(profile: Profile) -> dict:
    """The profile's table with trace files made absolute (the scenario lives elsewhere)."""
    from scenario.profiles import Sum, Trace

    if isinstance(profile, Trace) and profile.path is not None:
        return {"kind": "trace", "file": str(profile.path.resolve())}
    if isinstance(profile, Sum):
        return {"kind": "sum", "terms": [_absolute_traces(t) for t in profile.terms]}
    return profile.to_table()


def scenario_toml(links: int, profile: Profile, rate_per_link: float, duration: float,
                   impair: dict | None = None) -> str:
    """The generated scenario: ``links`` links ``obs/k/k+1``, each with ``profile`` and
    the link table keys ``impair`` (``Impairments.to_table()``)."""
    prof = toml.value(_absolute_traces(profile))
    extra = [f"{k} = {toml.value(v)}" for k, v in (impair or {}).items()]
    hz = max(rate_per_link, 1.0)
    # No agents tick here: the tick rate only has to admit the publication rate
    # (the release grid it sets is for paper links; these are network links).
    out = ['name = "stress"', "seed = 1", "",
           "[runtime]", f"publish_hz = {hz!r}", f"tick_hz = {max(hz, 200.0)!r}",
           f"duration = {max(duration, 1.0)!r}", ""]
    for k in range(links):
        out += ["[[links]]", 'kind = "obs"', f"src = {k}", f"dst = {k + 1}",
                f"profile = {prof}", *extra, ""]
    return "\n".join(out)

