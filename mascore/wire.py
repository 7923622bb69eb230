"""The wire format shared by agentd and netem: key layout and msgpack envelope.

Key layout (``<run>`` is the run id, agents are integers, 0 is the leader)::

    mas/<run>/raw/<kind>/<src>          a message of agent <src> for netem (kind obs|act)
    mas/<run>/raw/out/<src>             agent <src>'s period bundle: its obs and act of
                                        one publication tick, in one message
    mas/<run>/link/<kind>/<src>/<dst>   netem's delayed copy for receiver <dst>
    mas/<run>/link/in/<dst>             netem's bundle for <dst>: every sample released
                                        to it at one instant, in one message
    mas/<run>/tel/<src>                 undelayed telemetry for the monitor
    mas/<run>/netem/stats/<shard>       netem's per-link counters (periodic)
    mas/<run>/netem/admin               netem's queryable (links, reconfigure)
    mas/<run>/alive/<agent>             liveliness token of a running agent
    mas/<run>/probe/<n>                 the transport probe (before the run)

Every key, and every key expression subscribed to (``raw_expr``, ``link_expr``,
``tel_expr``, ``stats_expr``, ``alive_expr``, ``tree_expr``, ``run_expr``), is built by a
function of this module; no other module spells a key.

``obs`` carries an observer state (the leader's: its own state), ``act`` an
actuation command, which netem delays from follower i back to follower i's
plant (link ``act/i/i``).

Envelope: a msgpack map with short keys::

    v    int     format version (``VERSION``)
    run  str     run id
    k    str     kind: obs | act | tel
    src  int     sender id (0 = leader)
    seq  int     per (sender, kind) sequence number, from 0
    t    int     send time, scenario nanoseconds since the run's epoch
    x    [float] the vector
    aux  {str: [float]}  optional named vectors (telemetry only)

Send time is *scenario* time (``s * (wall - epoch)``, see ``mascore.clock``), so
receivers and netem compare it with their own scenario clock directly.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Mapping, NamedTuple

import msgpack

from mascore.errors import WireError

VERSION = 1
KINDS = ("obs", "act", "tel")
#: Largest payload accepted by default (a 6-state vector is ~100 bytes).
MAX_PAYLOAD = 64 * 1024
#: Every reason a message can be rejected for; each has its own counter.
REJECT_REASONS = (
    "oversize",
    "not_msgpack",
    "not_map",
    "missing_field",
    "bad_version",
    "wrong_run",
    "bad_kind",
    "bad_sender",
    "bad_seq",
    "bad_time",
    "future_time",
    "stale_time",
    "bad_vector",
    "bad_dimension",
    "non_finite",
    "bad_bundle",
)
#: Most items one bundle may carry (a receiver has one item per in-link per release).
MAX_BUNDLE = 256
_FIELDS = ("v", "run", "k", "src", "seq", "t", "x")
#: What ``msgpack.unpackb`` raises on bad input: its own errors (truncated data,
#: extra bytes, nesting too deep: ``UnpackException`` or ``ValueError``
#: subclasses), ``UnicodeDecodeError`` (a ``ValueError``) for a bad str, and
#: ``TypeError`` for an unhashable map key.
UNPACK_ERRORS = (msgpack.UnpackException, ValueError, TypeError)


def raw_key(run: str, kind: str, src: int) -> str:
    return f"mas/{run}/raw/{kind}/{src}"


#: The raw "kind" of an agent's period bundle (:func:`out_key`).
OUT = "out"


def out_key(run: str, src: int) -> str:
    """Agent ``src``'s period bundle for netem: ``[[kind, src, payload], ...]`` of one
    publication tick (:func:`pack_bundle`, no release instant), one message where
    there would be one per kind; netem takes each item as if on ``raw_key(kind, src)``."""
    return f"mas/{run}/raw/{OUT}/{src}"


def link_key(run: str, kind: str, src: int, dst: int) -> str:
    return f"mas/{run}/link/{kind}/{src}/{dst}"


def in_key(run: str, dst: int) -> str:
    """netem's bundle for receiver ``dst``: every sample released to it at one instant."""
    return f"mas/{run}/link/in/{dst}"


def tel_key(run: str, src: int) -> str:
    return f"mas/{run}/tel/{src}"


def stats_key(run: str, shard: str | int = 0) -> str:
    return f"mas/{run}/netem/stats/{shard}"


def admin_key(run: str) -> str:
    return f"mas/{run}/netem/admin"


def alive_key(run: str, agent: int) -> str:
    return f"mas/{run}/alive/{agent}"


# Key expressions (subscriptions): what a receiver listens to.


def raw_expr(run: str, kind: str = "*") -> str:
    """Every sender's raw messages of ``kind`` (``*``: obs, act and the period bundles)."""
    return f"mas/{run}/raw/{kind}/*"


def link_expr(run: str, kind: str | None = None) -> str:
    """Every delayed copy netem publishes (of ``kind`` only, when given)."""
    return f"mas/{run}/link/**" if kind is None else f"mas/{run}/link/{kind}/**"


def tel_expr(run: str) -> str:
    """Every agent's telemetry."""
    return f"mas/{run}/tel/*"


def stats_expr(run: str) -> str:
    """Every netem shard's stats."""
    return f"mas/{run}/netem/stats/*"


def alive_expr(run: str) -> str:
    """Every agent's liveliness token."""
    return f"mas/{run}/alive/*"


def probe_key(run: str, n: int) -> str:
    """The transport probe's key ``n`` (``agentd probe``: the run's router measured
    before the run, ``--time-scale auto``)."""
    return f"mas/{run}/probe/{int(n)}"


def probe_expr(run: str) -> str:
    """Every key of the transport probe."""
    return f"mas/{run}/probe/*"


def tree_expr(run: str, part: str) -> str:
    """Everything under ``mas/<run>/<part>`` (``raw``, ``tel``, ``link``...), e.g. for access rules."""
    return f"mas/{run}/{part}/**"


def run_expr(run: str) -> str:
    """Everything of the run."""
    return f"mas/{run}/**"


class Envelope(NamedTuple):
    """One message: what :func:`decode` returns and what the agent model reads.

    Immutable.  A :class:`~typing.NamedTuple` rather than a frozen dataclass,
    like :class:`netem.scheduler.Release` and :class:`agentd.state.Outbound`:
    the offline simulation builds one per message on its direct transport, and
    a frozen dataclass (``slots`` or not) costs about 1 us to build against
    0.25 us, about a tenth of the simulation's loop (measured on the paper's
    run).  The model (:meth:`agentd.model.Follower.step`) reads ``kind``,
    ``src``, ``t_ns`` and ``x``.

    Attributes
    ----------
    run : str
        Run id.
    kind : str
        ``obs``, ``act`` or ``tel``.
    src : int
        Sender id (0 = leader).
    seq : int
        Per (sender, kind) sequence number.
    t_ns : int
        Send time, scenario nanoseconds since the run's epoch.
    x : sequence of float
        The vector (a tuple from :func:`decode`; the simulation passes the
        sender's fresh array, never mutated afterwards).
    aux : mapping of str to tuple of float
        Named vectors (telemetry only; default: an empty read-only mapping).
    version : int
        Format version.
    """

    run: str
    kind: str
    src: int
    seq: int
    t_ns: int
    x: tuple[float, ...]
    aux: Mapping[str, tuple[float, ...]] = MappingProxyType({})
    version: int = VERSION

    @property
    def t(self) -> float:
        """Send time in scenario seconds."""
        return self.t_ns * 1e-9


def pack(run: str, kind: str, src: int, seq: int, t_ns: int, x, aux=None) -> bytes:
    """Fast path for senders: encode without building an :class:`Envelope`."""
    d = {"v": VERSION, "run": run, "k": kind, "src": src, "seq": seq, "t": t_ns,
         "x": [float(v) for v in x]}
    if aux:
        d["aux"] = {k: [float(v) for v in vs] for k, vs in aux.items()}
    return msgpack.packb(d, use_bin_type=True)


def _floats(values, reason_dim_ok=True) -> tuple[float, ...]:
    if not isinstance(values, (list, tuple)):
        raise WireError("bad_vector", "vector is not a list")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise WireError("bad_vector", "vector holds a non-number")
        f = float(v)
        if not math.isfinite(f):
            raise WireError("non_finite", "vector holds NaN or infinity")
        out.append(f)
    return tuple(out)


def pack_bundle(items, release_ns: int | None = None) -> bytes:
    """A bundle of envelopes: ``[[kind, src, payload], ...]`` (payloads unchanged).

    netem's per-receiver bundle carries its release instant first,
    ``[release_ns, [kind, src, payload], ...]`` (scenario ns): the receiver
    judges from it whether the delivery reached it by the tick that should use
    it (:func:`unpack_bundle_at`).  Telemetry bundles carry none.
    """
    body = [[k, s, p] for k, s, p in items]
    if release_ns is not None:
        body.insert(0, int(release_ns))
    return msgpack.packb(body, use_bin_type=True)


def unpack_bundle(payload: bytes, max_bytes: int = MAX_PAYLOAD,
                  max_items: int = MAX_BUNDLE) -> list[tuple[str, int, bytes]]:
    """The ``(kind, src, payload)`` items of a bundle; :class:`WireError` ``bad_bundle``
    (or ``oversize``) when it is not one.  Each item's payload is still to be
    validated by :func:`decode` (and its kind and sender checked against the item's)."""
    return unpack_bundle_at(payload, max_bytes, max_items)[1]


def unpack_bundle_at(payload: bytes, max_bytes: int = MAX_PAYLOAD,
                     max_items: int = MAX_BUNDLE) -> tuple[int | None, list[tuple[str, int, bytes]]]:
    """``(release_ns, items)`` of a bundle: its release instant (scenario ns; None when it
    carries none) and its items, as :func:`unpack_bundle`."""
    if len(payload) > max_bytes * 4:
        raise WireError("oversize", f"{len(payload)} bytes > {max_bytes * 4}")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except UNPACK_ERRORS as exc:
        raise WireError("bad_bundle", type(exc).__name__) from None
    if not isinstance(d, list) or len(d) > max_items + 1:
        raise WireError("bad_bundle", "not a list of at most "
                        f"{max_items} items" if isinstance(d, list) else type(d).__name__)
    release = None
    if d and isinstance(d[0], int) and not isinstance(d[0], bool):
        release = d.pop(0)
        if not 0 <= release < 2**63:
            raise WireError("bad_bundle", "release instant out of range")
    elif len(d) > max_items:
        raise WireError("bad_bundle", f"not a list of at most {max_items} items")
    out = []
    for item in d:
        if not (isinstance(item, list) and len(item) == 3 and isinstance(item[0], str)
                and isinstance(item[1], int) and not isinstance(item[1], bool)
                and isinstance(item[2], bytes)):
            raise WireError("bad_bundle", "an item is not [kind, src, payload]")
        out.append((item[0], item[1], item[2]))
    return release, out


def deliveries(key: str, payload: bytes) -> list[tuple[str, int, int, bytes]]:
    """``(kind, src, dst, payload)`` of what netem delivered on ``key``: one item for a
    per-link key ``.../link/<kind>/<src>/<dst>``, every item for a bundle
    ``.../link/in/<dst>`` (for observers: tests, benches, stress; raises WireError)."""
    parts = key.split("/")
    try:
        if len(parts) >= 5 and parts[-3] == "link" and parts[-2] == "in":
            dst = int(parts[-1])
            return [(k, s, dst, p) for k, s, p in unpack_bundle(payload)]
        if len(parts) >= 6 and parts[-4] == "link":
            return [(parts[-3], int(parts[-2]), int(parts[-1]), payload)]
    except ValueError:
        pass
    raise WireError("bad_bundle", f"not a delivery key: {key[:80]}")


def decode(
    payload: bytes,
    *,
    run: str | None = None,
    kinds: tuple[str, ...] = KINDS,
    senders: Mapping[int, int] | None = None,
    dims: Mapping[tuple[str, int], int] | None = None,
    now_ns: int | None = None,
    max_future_ns: int = 1_000_000_000,
    max_age_ns: int = 60_000_000_000,
    max_bytes: int = MAX_PAYLOAD,
) -> Envelope:
    """Parse and validate one payload; raise :class:`WireError` naming the reason.

    Parameters
    ----------
    payload : bytes
        The raw message.
    run : str, optional
        Expected run id; other runs' messages are rejected (``wrong_run``).
    kinds : tuple of str
        Kinds accepted by this receiver.
    senders : mapping, optional
        Accepted sender ids (keys); ``None`` accepts any non-negative id.
    dims : mapping, optional
        ``(kind, src) -> length`` of ``x``; a mismatch is ``bad_dimension``.
    now_ns : int, optional
        The receiver's scenario time; when given, a send time more than
        ``max_future_ns`` ahead (``future_time``) or ``max_age_ns`` behind
        (``stale_time``) is rejected.
    """
    if len(payload) > max_bytes:
        raise WireError("oversize", f"{len(payload)} bytes > {max_bytes}")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except UNPACK_ERRORS as exc:
        raise WireError("not_msgpack", type(exc).__name__) from None
    if not isinstance(d, dict):
        raise WireError("not_map", type(d).__name__)
    for f in _FIELDS:
        if f not in d:
            raise WireError("missing_field", f)
    if d["v"] != VERSION:
        raise WireError("bad_version", repr(d["v"])[:20])
    if run is not None and d["run"] != run:
        raise WireError("wrong_run", repr(d["run"])[:40])
    kind = d["k"]
    if kind not in kinds:
        raise WireError("bad_kind", repr(kind)[:20])
    src = d["src"]
    if isinstance(src, bool) or not isinstance(src, int) or src < 0 or (
        senders is not None and src not in senders
    ):
        raise WireError("bad_sender", repr(src)[:20])
    seq = d["seq"]
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise WireError("bad_seq", repr(seq)[:20])
    t = d["t"]
    if isinstance(t, bool) or not isinstance(t, int):
        raise WireError("bad_time", repr(t)[:30])
    if now_ns is not None:
        if t > now_ns + max_future_ns:
            raise WireError("future_time", f"{(t - now_ns) * 1e-9:.3f} s ahead")
        if t < now_ns - max_age_ns:
            raise WireError("stale_time", f"{(now_ns - t) * 1e-9:.3f} s old")
    x = _floats(d["x"])
    if dims is not None:
        want = dims.get((kind, src))
        if want is not None and len(x) != want:
            raise WireError("bad_dimension", f"{kind}/{src}: {len(x)} != {want}")
    aux = {}
    if "aux" in d:
        a = d["aux"]
        if not isinstance(a, dict):
            raise WireError("bad_vector", "aux is not a map")
        for k, vs in a.items():
            if not isinstance(k, str):
                raise WireError("bad_vector", "aux key is not a string")
            aux[k] = _floats(vs)
    return Envelope(run=d["run"], kind=kind, src=src, seq=seq, t_ns=t, x=x, aux=aux)


class RejectCounter:
    """A counter per rejection reason, plus the total of accepted messages."""

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected = {r: 0 for r in REJECT_REASONS}

    def reject(self, err: WireError) -> None:
        self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict:
        return {"accepted": self.accepted, "rejected": dict(self.rejected)}
