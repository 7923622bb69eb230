"""The scenario's link table: one :class:`LinkSpec` per delayed message stream.

A scenario file declares one ``[[links]]`` table per link::

    [[links]]
    kind = "obs"                 # obs: j's observer state to i; act: i's actuation to its plant
    src = 2                      # sender (0 = the leader)
    dst = 4                      # receiver (act links: src == dst)
    profile = { kind = "sin", offset = 6.0, amp = 4.0, omega = 2.0 }   # see scenario.profiles
    semantics = "paper"          # paper | network (default: the scenario's `semantics`)
    ordering = "exact"           # exact (default) | fifo (network semantics only)
    jitter = { dist = "normal", scale = 0.002 }                       # optional, see below
    loss = { model = "gilbert", p_gb = 0.01, p_bg = 0.3 }              # optional, see below
    duplicate = 0.0              # probability that a message is delivered twice
    seed = 12345                 # optional; default derived from the scenario seed + link name
    queue_limit = 4096           # optional; default sized from the largest delay and the rate

Jitter (scenario seconds, added to ``tau(send time)``, the total clipped at 0)::

    { dist = "uniform",   scale = s }             # U(-s, s)
    { dist = "normal",    scale = s }             # N(0, s^2)
    { dist = "pareto",    scale = s, shape = a }  # s * Lomax(a) >= 0, heavy tail (a > 0)
    { dist = "lognormal", scale = s, shape = g }  # s * LogNormal(0, g) > 0, heavy tail
    optional: cap = c                             # |jitter| <= c

Loss::

    { model = "bernoulli", p = p }                                  # each message lost w.p. p
    { model = "gilbert", p_gb = a, p_bg = b, loss_good = 0, loss_bad = 1 }
        # Gilbert-Elliott: two-state Markov chain (good -> bad w.p. p_gb per
        # message, bad -> good w.p. p_bg), loss probability loss_good / loss_bad.

Delay semantics (``semantics``)::

    "network"   a message sent at t_s is released at t_s + tau(t_s); the receiver
                keeps the freshest sample (largest send time)
    "paper"     the paper's observer, xi_j(t - tau(t)): at every release instant t of
                the link's grid (the publish period), the receiver is given the
                sample with the latest send time <= t - tau(t), also where t - tau(t)
                runs backwards; the receiver uses the latest *delivered* sample

A ``paper`` link takes loss (a lost sample is never delivered; the one before it
stays due) but not jitter, duplication or an ordering, which only mean something
for messages released one by one.

Everything is validated strictly: unknown keys are refused and every error is
one line naming the field, e.g. ``links[4].profile.omega: must be a finite
number, got 'x'``.

A running link is changed with :func:`update_link` (the proxy's ``set_link``
admin op): any keys but ``kind``, ``src`` and ``dst``, each validated by the
same code as in the file (:func:`parse_link_field`, which ``netem stress``
uses for its ``--jitter``, ``--loss``, ``--duplicate`` and ``--ordering``).

Length: slightly over the project's ~400-line guide because the module
docstring documents the whole ``[[links]]`` format next to its parser.
"""

from __future__ import annotations

import hashlib
import math
import pathlib
from dataclasses import dataclass, replace
from typing import Any

from mascore import validators as val
from mascore.errors import ConfigError
from scenario import schema as S
from scenario.profiles import Profile, first_negative, negative_message, parse_profile

__all__ = [
    "LinkSpec",
    "JitterSpec",
    "LossSpec",
    "parse_link",
    "parse_link_field",
    "parse_links",
    "update_link",
    "UPDATABLE_KEYS",
    "derive_seed",
    "link_name",
    "LINK_KINDS",
    "ORDERINGS",
    "SEMANTICS",
    "impairment_table",
    "DEFAULT_RATE_HZ",
]

LINK_KINDS = S.LINK.fields["kind"].values
ORDERINGS = S.LINK.fields["ordering"].values
SEMANTICS = S.LINK.fields["semantics"].values
JITTER_DISTS = tuple(S.JITTER.variants)
LOSS_MODELS = tuple(S.LOSS.variants)
#: Message rate assumed for the default queue limit when none is known (the paper's 100 Hz).
DEFAULT_RATE_HZ = 100.0
#: Smallest default queue limit, whatever the delay.
MIN_QUEUE_LIMIT = 1024
_LINK_KEYS = tuple(S.LINK.fields)


def link_name(kind: str, src: int, dst: int) -> str:
    """``"obs/2/4"``: the link's name in stats, traces and the admin queryable."""
    return f"{kind}/{src}/{dst}"


def derive_seed(scenario_seed: int, name: str) -> int:
    """A link's default seed: SHA-256 of the scenario seed and link name (63 bits).

    Stable across processes and Python versions (unlike ``hash()``).
    """
    h = hashlib.sha256(f"{int(scenario_seed)}:{name}".encode()).digest()
    return int.from_bytes(h[:8], "big") >> 1


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class JitterSpec:
    """Random delay added to ``tau`` (scenario seconds).  See the module docstring."""

    dist: str
    scale: float
    shape: float | None = None
    cap: float | None = None

    def __post_init__(self) -> None:
        val.choice(self.dist, "jitter.dist", JITTER_DISTS)

    def bound(self, quantile: float = 0.9999) -> float:
        """A practical upper bound of the jitter (the cap, or a high quantile)."""
        if self.cap is not None:
            return self.cap
        if self.dist == "uniform":
            return self.scale
        if self.dist == "normal":
            return 4.0 * self.scale
        if self.dist == "pareto":  # Lomax: P(X > x) = (1 + x/s)^-a
            return self.scale * ((1.0 - quantile) ** (-1.0 / float(self.shape)) - 1.0)
        # lognormal: quantile of exp(g Z), Z ~ N(0,1); z_0.9999 ~ 3.719
        return self.scale * math.exp(float(self.shape) * 3.719)

    def to_table(self) -> dict:
        d: dict[str, Any] = {"dist": self.dist, "scale": self.scale}
        if self.shape is not None:
            d["shape"] = self.shape
        if self.cap is not None:
            d["cap"] = self.cap
        return d


@dataclass(frozen=True)
class LossSpec:
    """Message loss: Bernoulli (``p``) or Gilbert-Elliott (the other four fields)."""

    model: str
    p: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        val.choice(self.model, "loss.model", LOSS_MODELS)

    @property
    def mean_rate(self) -> float:
        """Long-run fraction of messages lost."""
        if self.model == "bernoulli":
            return self.p
        if self.p_gb + self.p_bg == 0.0:
            return self.loss_good
        pi_bad = self.p_gb / (self.p_gb + self.p_bg)
        return (1 - pi_bad) * self.loss_good + pi_bad * self.loss_bad

    def to_table(self) -> dict:
        if self.model == "bernoulli":
            return {"model": "bernoulli", "p": self.p}
        return {"model": "gilbert", "p_gb": self.p_gb, "p_bg": self.p_bg,
                "loss_good": self.loss_good, "loss_bad": self.loss_bad}


@dataclass(frozen=True)
class LinkSpec:
    """One link: who sends to whom, with which delay profile and impairments.

    Attributes
    ----------
    kind : str
        ``obs`` (observer state j -> i) or ``act`` (actuation i -> i's plant).
    src, dst : int
        Sender and receiver ids (0 = the leader; ``act`` links have src == dst).
    profile : Profile
        ``tau(t)`` in scenario seconds, evaluated at the message's send time.
    semantics : str
        ``network`` (release at ``t_s + tau(t_s)``) or ``paper`` (at each grid
        instant ``t``, the latest sample sent at or before ``t - tau(t)``).
    ordering : str
        ``exact``: each message at its own target, so messages may overtake;
        ``fifo``: never released before the previous message on the link.
    jitter, loss : JitterSpec or LossSpec or None
    duplicate : float
        Probability that a message is released twice.
    seed : int
        Seed of this link's random stream.
    queue_limit : int or None
        Most messages held at once; None sizes it from the profile's largest
        delay and the message rate (:meth:`resolved_queue_limit`).
    """

    kind: str
    src: int
    dst: int
    profile: Profile
    semantics: str = "network"
    ordering: str = "exact"
    jitter: JitterSpec | None = None
    loss: LossSpec | None = None
    duplicate: float = 0.0
    seed: int = 0
    queue_limit: int | None = None

    @property
    def name(self) -> str:
        return link_name(self.kind, self.src, self.dst)

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.kind, self.src, self.dst)

    def max_delay(self, horizon: float | None = None) -> float:
        """Largest delay (profile maximum plus the jitter bound), scenario seconds."""
        hi = self.profile.bounds(horizon)[1]
        if self.jitter is not None:
            hi += self.jitter.bound()
        return hi

    def resolved_queue_limit(self, rate_hz: float = DEFAULT_RATE_HZ,
                             horizon: float | None = None, headroom: float = 2.0) -> int:
        """The queue limit: explicit, or ``headroom * rate * max_delay`` (>= 1024).

        ``rate_hz`` is the message rate on the link in messages per *scenario*
        second; at time scale ``s >= 1`` with a wall-clock publish rate ``r``
        that is ``r / s``, so passing the wall-clock rate is conservative.
        """
        if self.queue_limit is not None:
            return self.queue_limit
        n = headroom * rate_hz * self.max_delay(horizon) * (1.0 + self.duplicate)
        return max(MIN_QUEUE_LIMIT, int(math.ceil(n)))

    def replace(self, **changes: Any) -> "LinkSpec":
        return replace(self, **changes)

    def to_table(self) -> dict:
        """The ``[[links]]`` table of this link (round trip with :func:`parse_link`)."""
        d: dict[str, Any] = {
            "kind": self.kind, "src": self.src, "dst": self.dst,
            "profile": self.profile.to_table(), "semantics": self.semantics,
            "ordering": self.ordering,
        }
        d.update(impairment_table(self.jitter, self.loss, self.duplicate))
        d["seed"] = self.seed
        if self.queue_limit is not None:
            d["queue_limit"] = self.queue_limit
        return d


def impairment_table(jitter: JitterSpec | None, loss: LossSpec | None,
                     duplicate: float) -> dict:
    """The ``jitter``, ``loss`` and ``duplicate`` keys of a link table (only those set)."""
    d: dict[str, Any] = {}
    if jitter is not None:
        d["jitter"] = jitter.to_table()
    if loss is not None:
        d["loss"] = loss.to_table()
    if duplicate:
        d["duplicate"] = duplicate
    return d


# --------------------------------------------------------------------------- parsing


def _parse_jitter(v: Any, where: str) -> JitterSpec:
    dist, keys = S.JITTER.variant(v, where, ConfigError)
    t = keys.read(v, where, ConfigError)
    return JitterSpec(dist=dist, scale=t["scale"], shape=t.get("shape"), cap=t["cap"])


def _parse_loss(v: Any, where: str) -> LossSpec:
    model, keys = S.LOSS.variant(v, where, ConfigError)
    t = keys.read(v, where, ConfigError)
    del t["model"]
    return LossSpec(model=model, **t)


#: The link table's keys other than kind/src/dst, each with its validator
#: ``(value, field path, base_dir) -> value``, shared by :func:`parse_link`,
#: :func:`parse_link_field` and :func:`update_link`.
_FIELD_PARSERS: dict[str, Any] = {
    "profile": lambda v, f, b: parse_profile(v, base_dir=b, where=f),
    "jitter": lambda v, f, b: _parse_jitter(v, f),
    "loss": lambda v, f, b: _parse_loss(v, f),
    **{k: (lambda node: lambda v, f, b: node.check(v, f, ConfigError))(S.LINK.fields[k])
       for k in ("semantics", "ordering", "duplicate", "seed", "queue_limit")},
}
#: Keys of :data:`_FIELD_PARSERS` that may be reset to their absent-key default
#: with ``null`` in :func:`update_link` (``profile`` is required; a link's
#: default ``seed`` depends on the scenario seed, which a running link no longer knows).
_NULLABLE = {"ordering": "exact", "jitter": None, "loss": None, "duplicate": 0.0,
             "queue_limit": None}
#: Keys that may be updated on a running link (every key but the link's name).
UPDATABLE_KEYS = tuple(k for k in _LINK_KEYS if k in _FIELD_PARSERS)


def parse_link_field(key: str, value: Any, *, base_dir: pathlib.Path | None = None,
                     where: str | None = None) -> Any:
    """Validate one value of a link table, exactly as :func:`parse_link` does.

    Parameters
    ----------
    key : str
        One of :data:`UPDATABLE_KEYS` (``profile``, ``ordering``, ``jitter``,
        ``loss``, ``duplicate``, ``seed``, ``queue_limit``).
    value : object
        The value as read from TOML or JSON.
    base_dir : pathlib.Path, optional
        Directory that trace files are relative to.
    where : str, optional
        Field path used in error messages (default: ``key``), e.g. ``"--loss"``.

    Returns
    -------
    object
        The :class:`LinkSpec` attribute value: a :class:`Profile`, ``str``,
        :class:`JitterSpec`, :class:`LossSpec`, ``float`` or ``int``.

    Raises
    ------
    ConfigError
        One line naming the field.
    """
    if key not in _FIELD_PARSERS:
        raise ConfigError(f"{where or key}: unknown key (allowed: {', '.join(UPDATABLE_KEYS)})")
    return _FIELD_PARSERS[key](value, where or key, base_dir)


def update_link(spec: LinkSpec, table: Any, *, base_dir: pathlib.Path | None = None,
                where: str = "table") -> LinkSpec:
    """``spec`` with the keys of ``table`` replaced, each validated as in :func:`parse_link`.

    Keys not in ``table`` keep their current value; ``null`` (None) resets
    ``ordering``, ``jitter``, ``loss``, ``duplicate`` or ``queue_limit`` to the
    value an absent key has in the scenario file.  ``kind``, ``src`` and
    ``dst`` name the link and cannot be changed.

    Parameters
    ----------
    spec : LinkSpec
        The link now.
    table : mapping
        Some of :data:`UPDATABLE_KEYS` (JSON from the admin queryable).
    base_dir : pathlib.Path, optional
        Directory that trace files are relative to.
    where : str
        Field path used in error messages (``table.loss.p: ...``).

    Returns
    -------
    LinkSpec
        The new spec; ``spec`` itself is unchanged (and nothing is returned on error).

    Raises
    ------
    ConfigError
        One line naming the first bad key.
    """
    t = val.table(table, where)
    changes: dict[str, Any] = {}
    for k, v in t.items():
        field = f"{where}.{k}"
        if k in ("kind", "src", "dst"):
            raise ConfigError(f"{field}: cannot be changed (kind, src and dst name the link)")
        if k == "semantics" and v != spec.semantics:
            raise ConfigError(f"{field}: cannot be changed on a running link (the receiver's "
                              f"policy depends on it)")
        if k not in _FIELD_PARSERS:
            raise ConfigError(f"{field}: unknown key (allowed: {', '.join(UPDATABLE_KEYS)})")
        if v is None:
            if k not in _NULLABLE:
                raise ConfigError(f"{field}: cannot be null (only "
                                  f"{', '.join(_NULLABLE)} can be reset to their default)")
            changes[k] = _NULLABLE[k]
        else:
            changes[k] = _FIELD_PARSERS[k](v, field, base_dir)
    out = spec.replace(**changes) if changes else spec
    check_semantics(out, where)
    return out


def parse_link(table: Any, *, base_dir: pathlib.Path | None = None, seed: int = 0,
               where: str = "links[0]", default_semantics: str = "network") -> LinkSpec:
    """Validate one ``[[links]]`` table into a :class:`LinkSpec`.

    Parameters
    ----------
    table : mapping
        The table as read from TOML (or JSON, for the admin queryable).
    base_dir : pathlib.Path, optional
        Directory that trace files are relative to (the scenario's directory).
    seed : int
        The scenario seed; the link's default seed is derived from it.
    where : str
        Field path used in error messages.
    default_semantics : str
        The semantics of a link whose table has no ``semantics`` key.
    """
    t = val.table(table, where, _LINK_KEYS)
    kind, src, dst = (val.key(t, k, where, S.LINK.fields[k].check, error=ConfigError)
                      for k in ("kind", "src", "dst"))
    if kind == "act" and src != dst:
        raise ConfigError(f"{where}.dst: an act link goes back to its own plant (src == dst), "
                          f"got src={src}, dst={dst}")
    if kind == "obs" and src == dst:
        raise ConfigError(f"{where}.dst: an obs link joins two agents (src != dst), got {src}")
    val.table(t, where, required=("profile",))
    fields: dict[str, Any] = {"seed": derive_seed(seed, link_name(kind, src, dst))}
    for k in UPDATABLE_KEYS:  # the scenario file's key order, so the first bad key is named
        if k in t:
            fields[k] = _FIELD_PARSERS[k](t[k], f"{where}.{k}", base_dir)
    fields.setdefault("semantics", default_semantics)
    spec = LinkSpec(kind=kind, src=src, dst=dst, **fields)
    check_semantics(spec, where)
    return spec


def check_semantics(spec: LinkSpec, where: str) -> None:
    """A ``paper`` link takes no jitter, duplication or ordering (one line naming the key)."""
    if spec.semantics != "paper":
        return
    for key, bad in (("jitter", spec.jitter is not None), ("duplicate", spec.duplicate > 0),
                     ("ordering", spec.ordering != "exact")):
        if bad:
            raise ConfigError(f"{where}.{key}: applies to network semantics only (messages "
                              f"released one by one); this link has semantics = \"paper\"")


def parse_links(tables: Any, *, base_dir: pathlib.Path | None = None, seed: int = 0,
                where: str = "links", horizon: float | None = None,
                default_semantics: str = "network") -> tuple[LinkSpec, ...]:
    """Validate a scenario's ``[[links]]`` array; refuse duplicate ``(kind, src, dst)``.

    ``horizon`` is the scenario's duration: a profile that goes negative on
    ``[0, horizon]`` without ``clip = true`` is refused, naming the time and
    value (:func:`scenario.profiles.first_negative`; a trace's rows are checked
    whatever the horizon).  ``default_semantics`` is the semantics of a link
    whose table has none (the scenario's ``semantics``).
    """
    val.array(tables, where, what="an array of tables ([[links]])")
    val.integer(seed, "seed")
    out: list[LinkSpec] = []
    seen: dict[tuple[str, int, int], int] = {}
    for i, tab in enumerate(tables):
        w = f"{where}[{i}]"
        spec = parse_link(tab, base_dir=base_dir, seed=seed, where=w,
                          default_semantics=default_semantics)
        if horizon is not None and not spec.profile.clip:
            found = first_negative(spec.profile, horizon)
            if found is not None:
                raise ConfigError(f"{w}.profile: {negative_message(found)}")
        if spec.key in seen:
            raise ConfigError(f"{w}: duplicate link {spec.name} (also {where}[{seen[spec.key]}])")
        seen[spec.key] = i
        out.append(spec)
    return tuple(out)
