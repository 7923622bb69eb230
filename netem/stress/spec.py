"""What a ``netem stress`` run is asked to do: the delay profile, the impairments, the run.

:func:`parse_profile_spec` and :func:`parse_impairments` read the command
line's forms (validated by the link table's own parsers); :class:`StressConfig`
is the whole run, validated when it is built.  Every problem is one line of
:class:`mascore.errors.ConfigError` naming the option.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

from mascore import wire
from mascore.errors import ConfigError
from scenario.links import JitterSpec, LossSpec, impairment_table, parse_link_field
from scenario.profiles import Profile, parse_profile

__all__ = ["parse_profile_spec", "Impairments", "describe_table", "parse_impairments",
           "StressConfig", "RECEIVE_PATHS"]

#: The proxies' ``--receive`` choices (``None``: ``netem run``'s default).
RECEIVE_PATHS = ("channel", "callback")


def parse_profile_spec(spec: str) -> Profile:
    """``constant:V``, ``sin:OFFSET,AMP,OMEGA[,PHASE]``, ``cos:...`` or a JSON profile table."""
    s = spec.strip()
    if s.startswith("{"):
        try:
            table = json.loads(s)
        except ValueError as exc:
            raise ConfigError(f"--profile: not JSON: {exc}") from None
        return parse_profile(table, where="--profile")
    kind, _, rest = s.partition(":")
    try:
        vals = [float(v) for v in rest.split(",")] if rest else []
    except ValueError:
        raise ConfigError(f"--profile: numbers expected after '{kind}:', got {rest!r}") from None
    if kind == "constant" and len(vals) == 1:
        table = {"kind": "constant", "value": vals[0]}
    elif kind in ("sin", "cos") and len(vals) in (3, 4):
        table = {"kind": kind, "offset": vals[0], "amp": vals[1], "omega": vals[2]}
        if len(vals) == 4:
            table["phase"] = vals[3]
    else:
        raise ConfigError(
            f"--profile: expected constant:V, sin:OFF,AMP,OMEGA[,PHASE], cos:... or a JSON "
            f"table, got {spec!r}")
    return parse_profile(table, where="--profile")



@dataclass(frozen=True)
class Impairments:
    """The impairments ``netem stress`` puts on every generated link.

    Attributes
    ----------
    jitter : JitterSpec or None
    loss : LossSpec or None
    duplicate : float
        Probability that a message is released twice.
    ordering : str
        ``exact`` or ``fifo``.
    """

    jitter: JitterSpec | None = None
    loss: LossSpec | None = None
    duplicate: float = 0.0
    ordering: str = "exact"

    def to_table(self) -> dict:
        """The link table keys that differ from the scenario file's defaults."""
        d: dict = {"ordering": self.ordering} if self.ordering != "exact" else {}
        d.update(impairment_table(self.jitter, self.loss, self.duplicate))
        return d

    def describe(self) -> str:
        """One line, e.g. ``loss model=bernoulli p=0.1, duplicate 0.05`` (``none`` if none)."""
        return describe_table(self.to_table())


def describe_table(table: dict) -> str:
    """:meth:`Impairments.describe` of ``Impairments.to_table()`` (e.g. a result's ``impairments``)."""

    def fmt(v) -> str:
        return f"{v:g}" if isinstance(v, float) else str(v)

    parts = []
    for k, v in table.items():
        if isinstance(v, dict):
            parts.append(f"{k} " + " ".join(f"{a}={fmt(b)}" for a, b in v.items()))
        else:
            parts.append(f"{k} {fmt(v)}")
    return ", ".join(parts) or "none"


def _table_option(key: str, value) -> object:
    """A table-valued option (``--jitter``, ``--loss``): JSON text, a mapping or a spec."""
    where = f"--{key}"
    if isinstance(value, (JitterSpec, LossSpec)):
        return value
    if isinstance(value, str):
        text = value.strip()
        if not text.startswith("{"):
            example = ('{"dist": "normal", "scale": 0.002}' if key == "jitter"
                       else '{"model": "bernoulli", "p": 0.1}')
            raise ConfigError(f"{where}: expected a JSON table such as {example}, got {value!r}")
        try:
            value = json.loads(text)
        except ValueError as exc:
            raise ConfigError(f"{where}: not JSON: {exc}") from None
    return parse_link_field(key, value, where=where)


def parse_impairments(*, jitter=None, loss=None, duplicate=None, ordering=None) -> Impairments:
    """Validate the stress run's impairment options with the link table's parser.

    Parameters
    ----------
    jitter, loss : str or mapping or spec, optional
        A JSON table (the command line), a mapping, or a parsed spec.
    duplicate : str or float, optional
        A probability.
    ordering : str, optional
        ``exact`` or ``fifo``.

    Raises
    ------
    ConfigError
        One line naming the option, e.g. ``--loss.p: must be a probability in
        [0, 1], got 1.5``.
    """
    out: dict = {}
    if jitter is not None:
        out["jitter"] = _table_option("jitter", jitter)
    if loss is not None:
        out["loss"] = _table_option("loss", loss)
    if duplicate is not None:
        if isinstance(duplicate, str):
            try:
                duplicate = json.loads(duplicate)
            except ValueError:
                pass  # the link table's validator names the bad value
        out["duplicate"] = parse_link_field("duplicate", duplicate, where="--duplicate")
    if ordering is not None:
        out["ordering"] = parse_link_field("ordering", ordering, where="--ordering")
    return Impairments(**out)



def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _is_int(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int)


@dataclass(frozen=True)
class StressConfig:
    """One ``netem stress`` run (see :mod:`netem.stress`); the command line's options.

    Validated when built: a bad value raises a one-line
    :class:`mascore.errors.ConfigError` naming the option, e.g.
    ``--links: must be >= 1, got 0``.  Build it with :meth:`from_options` to
    give the impairments in the command line's forms.

    Attributes
    ----------
    links : int
        Generated links ``obs/k/k+1``, k = 0 .. links-1.
    rate : float
        Messages per second, all links together.
    payload : int
        Approximate payload size in bytes (1 .. ``mascore.wire.MAX_PAYLOAD``).
    profile : scenario.profiles.Profile
        Every link's delay; a string is parsed by :func:`parse_profile_spec`.
    duration : float
        Seconds of traffic.
    shards : int
        Proxy processes (split by receiver).
    warmup : float
        Seconds at the start left out of the error percentiles.
    direct : bool
        No proxy: plain Zenoh pub/sub latency (no impairments allowed).
    port : int or None
        Router port (None: a free one).
    ready_timeout : float
        Seconds to wait for the proxies to announce themselves.
    rt_priority : int
        SCHED_FIFO priority for the proxies, router, publisher and receiver (0: off).
    nice : int
        Nice value for the same (0: unchanged).
    spin_us : float or None
        The proxies' ``--spin-us`` (None: ``netem run``'s default).
    receive : str or None
        The proxies' ``--receive`` (``channel`` or ``callback``; None: default).
    impairments : Impairments
        Put on every generated link.
    segment : float
        With the floor, the publisher alternates between the floor and the proxy
        in segments of about this many seconds (:mod:`netem.stress.schedule`).
    verbose : bool
        Print the proxies' logs at the end.
    """

    links: int = 10
    rate: float = 5000.0
    payload: int = 100
    profile: Profile | str = "sin:0.05,0.02,3"
    duration: float = 10.0
    shards: int = 1
    warmup: float = 1.0
    direct: bool = False
    port: int | None = None
    ready_timeout: float = 30.0
    rt_priority: int = 0
    nice: int = 0
    spin_us: float | None = None
    receive: str | None = None
    impairments: Impairments = field(default_factory=Impairments)
    segment: float = 0.5
    verbose: bool = False

    def __post_init__(self) -> None:
        if not _is_int(self.links) or self.links < 1:
            raise ConfigError(f"--links: must be >= 1, got {self.links}")
        if not _is_number(self.rate) or not self.rate > 0:
            raise ConfigError(f"--rate: must be > 0, got {self.rate}")
        if not _is_number(self.duration) or not self.duration > 0:
            raise ConfigError(f"--duration: must be > 0, got {self.duration}")
        if not _is_int(self.shards) or self.shards < 1:
            raise ConfigError(f"--shards: must be >= 1, got {self.shards}")
        if not _is_int(self.payload) or not 1 <= self.payload <= wire.MAX_PAYLOAD:
            raise ConfigError(f"--payload: must be in 1..{wire.MAX_PAYLOAD}, got {self.payload}")
        if not _is_number(self.warmup):
            raise ConfigError(f"--warmup: must be a number of seconds, got {self.warmup!r}")
        if not _is_number(self.ready_timeout) or not self.ready_timeout > 0:
            raise ConfigError(f"ready_timeout: must be > 0 seconds, got {self.ready_timeout!r}")
        if self.port is not None and (not _is_int(self.port) or not 0 < self.port < 65536):
            raise ConfigError(f"--port: must be in 1..65535, got {self.port!r}")
        if not _is_int(self.rt_priority) or not 0 <= self.rt_priority <= 99:
            raise ConfigError(f"--rt-priority: must be 0 (off) .. 99, got {self.rt_priority!r}")
        if not _is_int(self.nice) or not -20 <= self.nice <= 19:
            raise ConfigError(f"--nice: must be in -20..19, got {self.nice!r}")
        if self.spin_us is not None and (not _is_number(self.spin_us)
                                         or not 0 <= self.spin_us <= 100_000):
            raise ConfigError(f"--spin-us: must be in 0..100000, got {self.spin_us!r}")
        if self.receive is not None and self.receive not in RECEIVE_PATHS:
            raise ConfigError(f"--receive: must be one of {', '.join(RECEIVE_PATHS)}, "
                              f"got {self.receive!r}")
        if not _is_number(self.segment) or not self.segment > 0:
            raise ConfigError(f"--segment: must be > 0 seconds, got {self.segment!r}")
        if not isinstance(self.impairments, Impairments):
            raise ConfigError(f"impairments: expected an Impairments, got "
                              f"{type(self.impairments).__name__}")
        if self.direct:
            given = self.impairments.to_table()
            if given:
                raise ConfigError(f"--{next(iter(given))}: impairs the proxy's links; "
                                  "not with --direct")
        if isinstance(self.profile, str):
            object.__setattr__(self, "profile", parse_profile_spec(self.profile))
        elif not isinstance(self.profile, Profile):
            raise ConfigError(f"--profile: expected a spec string or a Profile, got "
                              f"{type(self.profile).__name__}")

    @classmethod
    def from_options(cls, *, jitter=None, loss=None, duplicate=None, ordering=None,
                     **fields) -> "StressConfig":
        """The config with the impairments in any form :func:`parse_impairments` takes.

        ``jitter``, ``loss``, ``duplicate`` and ``ordering`` are the command
        line's strings (or mappings, specs, numbers; None: not given); any of
        them given with ``direct=True`` is refused, even at its default value.
        ``fields`` are the other attributes.
        """
        imp = parse_impairments(jitter=jitter, loss=loss, duplicate=duplicate, ordering=ordering)
        if fields.get("direct"):
            for opt, v in (("jitter", jitter), ("loss", loss), ("duplicate", duplicate),
                           ("ordering", ordering)):
                if v is not None:
                    raise ConfigError(f"--{opt}: impairs the proxy's links; not with --direct")
        return cls(impairments=imp, **fields)

    @property
    def topology(self) -> str:
        """``direct`` (publisher -> router -> receiver), ``proxy-router`` (one shard:
        publisher -> proxy -> receiver, the proxy being the run's router) or
        ``sharded`` (publisher -> router -> proxies -> router -> receiver)."""
        return "direct" if self.direct else "proxy-router" if self.shards == 1 else "sharded"

    @property
    def hops(self) -> int:
        """Zenoh hops (TCP connections crossed) from the publisher to the receiver."""
        return 4 if self.topology == "sharded" else 2

    @property
    def n_floats(self) -> int:
        """Length of the published vector that gives about ``payload`` bytes."""
        return max(1, (self.payload - 40) // 9)

    @property
    def payload_bytes(self) -> int:
        """The exact size of one published message."""
        return len(wire.pack("stress", "obs", 0, 0, 0, [0.5] * self.n_floats))

    @property
    def max_delay(self) -> float:
        """Largest delay a message can get (profile over the run, plus the jitter's bound)."""
        jit = self.impairments.jitter
        return self.profile.bounds(self.duration + 5.0)[1] + (jit.bound() if jit else 0.0)
