"""``netem stress``: the proxy alone against synthetic traffic over real Zenoh sessions.

What runs (all on loopback, on a free port):

* a Zenoh router, in this process (:func:`mascore.bus.open_router`);
* ``--shards N`` proxy processes, each a real ``netem run`` on a generated
  scenario of ``--links L`` links ``obs/k/k+1`` (k = 0..L-1) with the
  ``--profile`` delay, sharded by receiver;
* one publisher process sending ``--rate`` messages per second in total,
  round-robin over the links' senders, each stamped with its send time;
* a subscriber on every link key, in this process, which timestamps each
  arrival first thing in the Zenoh callback.

Impairments: ``--jitter``, ``--loss``, ``--duplicate`` and ``--ordering`` put
the same keys on every generated link, in the forms of the scenario's link
table (:func:`netem.links.parse_link_field`; JSON where a table is needed),
e.g. ``--loss '{"model": "bernoulli", "p": 0.1}' --duplicate 0.05``.

Accounting: a message the proxy drops for the configured loss is not a
failure.  ``lost`` is the *unexpected* loss, ``sent - received -
dropped_loss`` with ``dropped_loss`` from the proxies' own stats (their last
publication, at exit), and the receiver must get exactly the copies the
proxies report as ``duplicated``; the report sets the loss and duplication
observed against the configured ones.

The release error of a message is *receiver time minus target*, the target
being ``wall_of(t_s + tau(t_s))`` recomputed from the profile (under
``--ordering fifo``: at least the previous message's target); it includes the
proxy's timing, two Zenoh hops and the subscriber's callback.  Messages sent
in the first ``--warmup`` seconds are left out of the error percentiles (not
out of the loss count).  With ``--jitter`` the receiver cannot know a
message's target, so the error reported is the proxies' own (publish time
minus each message's target, jitter included, from their stats: the worst
link's p50 / p99 over its last 8192 releases, warmup included, the hop to the
receiver not); the report says which error it gives.  The run fails (exit 1)
when p99 exceeds ``--budget-p99-ms`` (default 1 ms), p50 exceeds
``--budget-p50-ms`` (if set), or any message or copy is lost unexpectedly.

``--direct`` skips the proxy: the subscriber listens to the raw keys and the
error is receiver time minus send time, i.e. plain Zenoh pub/sub latency (the
baseline for the proxy's added latency at zero delay).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from mascore import wire
from mascore.errors import ConfigError
from mascore.host import host_steal, steal_fraction
from netem.links import JitterSpec, LossSpec, parse_link_field
from netem.profiles import Profile, parse_profile

__all__ = ["StressResult", "Impairments", "run_stress", "parse_profile_spec",
           "parse_impairments", "analyse", "add_stress_arguments", "stress_main_from_args",
           "free_port"]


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
        d: dict = {}
        if self.ordering != "exact":
            d["ordering"] = self.ordering
        if self.jitter is not None:
            d["jitter"] = self.jitter.to_table()
        if self.loss is not None:
            d["loss"] = self.loss.to_table()
        if self.duplicate:
            d["duplicate"] = self.duplicate
        return d

    def describe(self) -> str:
        """One line, e.g. ``loss model=bernoulli p=0.1, duplicate 0.05`` (``none`` if none)."""
        return _describe(self.to_table())


def _describe(table: dict) -> str:
    """:meth:`Impairments.describe` of ``Impairments.to_table()``."""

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


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_hwm_kb(pid: int) -> int | None:
    try:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _set_fifo(priority: int) -> int | None:
    """SCHED_FIFO for the calling thread; returns the previous policy (None if refused)."""
    try:
        old = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return old
    except (AttributeError, OSError) as exc:
        print(f"netem stress: SCHED_FIFO {priority} not applied ({exc})", file=sys.stderr)
        return None


def _read_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _publisher(connect: str, run_id: str, epoch_ns: int, srcs: list[int], rate: float,
               start_wall_ns: int, duration: float, n_floats: int, q,
               rt_priority: int = 0, nice: int = 0) -> None:
    """Child process: send ``rate`` msg/s round-robin over ``srcs`` for ``duration`` s."""
    if rt_priority:
        _set_fifo(rt_priority)
    if nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError:
            pass
    import zenoh

    from mascore.bus import zenoh_config
    from mascore.clock import ScenarioClock

    clock = ScenarioClock(epoch_ns=epoch_ns, scale=1.0)
    keys = [wire.raw_key(run_id, "obs", s) for s in srcs]
    vec = [0.5] * n_floats
    seqs = [0] * len(srcs)
    sent = 0
    total = int(rate * duration)
    period_ns = 1e9 / rate
    sess = zenoh.open(zenoh_config("client", connect=(connect,)))
    try:
        pubs = [sess.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                       priority=zenoh.Priority.REAL_TIME, express=True)
                for k in keys]
        puts = [p.put for p in pubs]
        while time.time_ns() < start_wall_ns:
            time.sleep(0.001)
        pack = wire.pack
        n = len(srcs)
        while sent < total:
            now = time.time_ns()
            due = min(total, int((now - start_wall_ns) / period_ns) + 1)
            while sent < due:
                j = sent % n
                puts[j](pack(run_id, "obs", srcs[j], seqs[j], clock.now_ns(), vec))
                seqs[j] += 1
                sent += 1
            nxt = start_wall_ns + sent * period_ns
            dt = (nxt - time.time_ns()) * 1e-9
            if dt > 0:
                time.sleep(dt)
        time.sleep(0.2)
        for p in pubs:
            p.undeclare()
    finally:
        sess.close()
    q.put({"sent": sent, "per_src": dict(zip(srcs, seqs))})


@dataclass(frozen=True)
class StressResult:
    """What one stress run measured.  Times in ms (wall clock).

    ``lost`` is the unexpected loss: ``sent - received - dropped_loss``, the
    messages that went missing other than those the proxies dropped for the
    configured loss.  ``duplicates`` are the extra copies the receiver got,
    ``proxy_duplicated`` those the proxies made; they must be equal.
    ``error_source`` says what the release error is: ``receiver`` (receiver
    time minus the jitter-free target, warmup excluded) or ``proxy`` (with
    jitter: the proxies' publish time minus each message's own target, from
    their stats; the worst link's p50 / p99).
    """

    links: int
    rate: float
    shards: int
    duration: float
    direct: bool
    payload_bytes: int
    sent: int
    received: int
    lost: int
    duplicates: int
    reordered: int
    throughput: float
    p50_ms: float
    p99_ms: float
    max_ms: float
    mean_ms: float
    measured: int
    rss_peak_kb: tuple[int, ...] = ()
    proxy_stats: dict = field(default_factory=dict, compare=False)
    load: tuple[float, float, float] = (0.0, 0.0, 0.0)
    missing: tuple[tuple[int, int], ...] = ()
    #: CPU time the proxies spent per forwarded message (all shards), microseconds.
    cpu_us_per_msg: float = math.nan
    #: The link table keys put on every link (``Impairments.to_table()``).
    impairments: dict = field(default_factory=dict)
    #: Long-run loss rate of the configured loss model (0 without one).
    loss_configured: float = 0.0
    #: From the proxies' stats: messages offered to their links, dropped for the
    #: configured loss, and extra copies made for the configured duplication.
    proxy_in: int = 0
    dropped_loss: int = 0
    proxy_duplicated: int = 0
    error_source: str = "receiver"
    #: Fraction of the host's CPU stolen by the hypervisor while traffic ran (NaN: unknown).
    steal: float = math.nan

    @property
    def stats_final(self) -> bool:
        """Whether every proxy's accounting comes from the stats it sent as it stopped."""
        return all(d.get("final") for d in self.proxy_stats.values())

    @property
    def missing_copies(self) -> int:
        """Copies the proxies made that the receiver did not get (negative: extra copies)."""
        return self.proxy_duplicated - self.duplicates

    def proxy_release_error(self) -> tuple[float, float] | None:
        """The proxies' own release error (publish - target), worst link's (p50, p99) in ms."""
        errs = [st["error"] for d in self.proxy_stats.values()
                for st in d.get("links", {}).values() if st["error"]["count"]]
        if not errs:
            return None
        return (max(e["p50_ns"] for e in errs) * 1e-6, max(e["p99_ns"] for e in errs) * 1e-6)

    def ok(self, budget_p99_ms: float = 1.0, budget_p50_ms: float | None = None) -> bool:
        """Within budget: no unexpected loss, every copy delivered, p99 (and p50) in budget."""
        if self.lost or self.missing_copies or not self.measured:
            return False
        if not self.p99_ms <= budget_p99_ms:
            return False
        return budget_p50_ms is None or self.p50_ms <= budget_p50_ms

    def report(self) -> str:
        mode = "direct Zenoh pub/sub (no proxy)" if self.direct else f"{self.shards} shard(s)"
        imp = self.impairments
        lines = [
            f"stress: {self.links} links, {self.rate:g} msg/s total, {self.duration:g} s, "
            f"{self.payload_bytes} B payload, {mode}",
        ]
        if imp:
            lines.append(f"  impairments on every link: {_describe(imp)}")
        expected = (f" (unexpected; {self.dropped_loss} dropped by the configured loss)"
                    if "loss" in imp else "")
        lines.append(
            f"  sent {self.sent}, received {self.received}, lost {self.lost}{expected}, "
            f"duplicates {self.duplicates}, reordered (receiver) {self.reordered}")
        if "loss" in imp:
            seen = (self.sent - self.received) / self.sent if self.sent else math.nan
            lines.append(
                f"  loss: configured {100 * self.loss_configured:.2f} % (long-run mean), "
                f"proxy dropped {self.dropped_loss} of {self.proxy_in} "
                f"({_pct(self.dropped_loss, self.proxy_in)}), receiver missed "
                f"{self.sent - self.received} of {self.sent} ({100 * seen:.2f} %)")
        if "duplicate" in imp or self.duplicates or self.proxy_duplicated:
            kept = self.proxy_in - self.dropped_loss
            lines.append(
                f"  duplication: configured {100 * float(imp.get('duplicate', 0.0)):.2f} %, "
                f"proxy duplicated {self.proxy_duplicated} of {kept} "
                f"({_pct(self.proxy_duplicated, kept)}), receiver got {self.duplicates} extra "
                f"copies ({self.missing_copies} missing)")
        lines.append(f"  throughput {self.throughput:.0f} msg/s")
        stats = (f"p50 {self.p50_ms:.3f} ms, p99 {self.p99_ms:.3f} ms, max {self.max_ms:.3f} ms, "
                 f"mean {self.mean_ms:.3f} ms")
        if self.error_source == "proxy":
            lines.append(
                f"  release error (proxy publish - per-message target with jitter, from the "
                f"proxy's stats; worst link's p50/p99 over its last 8192 releases, warmup "
                f"included, hop to the receiver excluded) over {self.measured} msgs: {stats}")
        else:
            target = ("send time" if self.direct else
                      "jitter-free fifo target" if imp.get("ordering") == "fifo" else
                      "jitter-free target")
            lines.append(f"  release error (receiver - target) over {self.measured} msgs, "
                         f"against the {target}: {stats}")
            own = self.proxy_release_error()
            if own is not None:
                lines.append(
                    f"  of which the proxy's own timing (publish - target, from its stats; "
                    f"worst link, last 8192 releases): p50 {own[0]:.3f} ms, "
                    f"p99 {own[1]:.3f} ms")
        if self.missing and self.lost:
            lines.append("  not received (src:seq"
                         + (", including those lost on purpose" if "loss" in imp else "")
                         + "): " + " ".join(f"{a}:{b}" for a, b in self.missing[:12]))
        if self.proxy_stats and not self.stats_final:
            lines.append("  proxy stats: a proxy's final stats did not arrive; its loss and "
                         "duplication counts are from its last periodic stats")
        if self.cpu_us_per_msg == self.cpu_us_per_msg:
            lines.append(f"  proxy CPU per message: {self.cpu_us_per_msg:.1f} us "
                         f"(one core saturates near {1e6 / self.cpu_us_per_msg:.0f} msg/s)")
        if self.rss_peak_kb:
            lines.append("  proxy peak RSS: " + ", ".join(f"{k / 1024:.1f} MiB"
                                                         for k in self.rss_peak_kb))
        steal = (f"; CPU stolen by the hypervisor while traffic ran: {100 * self.steal:.1f} %"
                 if self.steal == self.steal else "")
        lines.append(f"  load average {self.load[0]:.2f} {self.load[1]:.2f} {self.load[2]:.2f}"
                     f" on {os.cpu_count()} cores{steal}")
        return "\n".join(lines)


def _pct(n: int, d: int) -> str:
    return f"{100.0 * n / d:.2f} %" if d else "-"


def analyse(
    arrivals: list[tuple[int, bytes]],
    pub_result: dict,
    proxy_stats: dict[str, dict],
    *,
    profile: Profile,
    impairments: Impairments,
    epoch_ns: int,
    warm_ns: int,
    direct: bool = False,
    links: int,
    rate: float,
    shards: int,
    duration: float,
    payload_bytes: int,
    rss_peak_kb: tuple[int, ...] = (),
    cpu_s: float | None = None,
    load: tuple[float, float, float] = (0.0, 0.0, 0.0),
    steal: float = math.nan,
) -> StressResult:
    """Turn a stress run's raw observations into a :class:`StressResult`.

    Parameters
    ----------
    arrivals : list of (int, bytes)
        Receiver wall-clock ns and the payload of every arrival, copies included.
    pub_result : dict
        The publisher's ``{"sent": n, "per_src": {src: messages sent}}``.
    proxy_stats : dict
        Each shard's last stats map (``mas/<run>/netem/stats/<K>``) by shard name.
    profile : Profile
        The links' delay (all links share it).
    impairments : Impairments
        What the links were given on top of the profile.
    epoch_ns : int
        Wall clock of scenario time 0 (time scale 1).
    warm_ns : int
        Scenario ns before which messages are left out of the receiver's error.
    direct : bool
        No proxy: the target is the send time.
    links, rate, shards, duration, payload_bytes, rss_peak_kb, load
        Copied into the result.
    cpu_s : float, optional
        CPU seconds the proxies spent; None without proxies.
    """
    fifo = impairments.ordering == "fifo" and not direct
    seen: dict[tuple[int, int], int] = {}
    max_seq: dict[int, int] = {}
    firsts: list[tuple[int, int, int, int]] = []  # (src, seq, send ns, receiver wall ns)
    reordered = 0
    first = last = None
    for t_recv, data in arrivals:
        try:
            env = wire.decode(data)
        except Exception:
            continue
        key = (env.src, env.seq)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > 1:
            continue
        if env.seq < max_seq.get(env.src, -1):
            reordered += 1
        else:
            max_seq[env.src] = env.seq
        firsts.append((env.src, env.seq, env.t_ns, t_recv))
        first = t_recv if first is None else min(first, t_recv)
        last = t_recv if last is None else max(last, t_recv)

    # Proxy-side accounting (all shards, their last stats).
    tot = {k: sum(int(st[k]) for d in proxy_stats.values() for st in d["links"].values())
           for k in ("in", "dropped_loss", "duplicated")}
    error_source = "proxy" if (impairments.jitter is not None and not direct) else "receiver"
    if error_source == "receiver":
        errs: list[int] = []
        if fifo:  # offer order is seq order per sender; a fifo target is the running maximum
            firsts.sort()
        prev: dict[int, int] = {}
        for src, _seq, t_ns, t_recv in firsts:
            target = t_ns if direct else t_ns + int(profile.tau(t_ns * 1e-9) * 1e9)
            if fifo:
                target = prev[src] = max(target, prev.get(src, target))
            if t_ns >= warm_ns:
                errs.append(t_recv - (epoch_ns + target))
        e = np.asarray(errs, dtype=float) * 1e-6
        measured = int(e.size)
        p50 = float(np.percentile(e, 50)) if e.size else math.nan
        p99 = float(np.percentile(e, 99)) if e.size else math.nan
        mx = float(e.max()) if e.size else math.nan
        mean = float(e.mean()) if e.size else math.nan
    else:
        errs_by_link = [st["error"] for d in proxy_stats.values() for st in d["links"].values()
                        if st["error"]["count"]]
        measured = sum(int(x["count"]) for x in errs_by_link)
        if measured:
            p50 = max(x["p50_ns"] for x in errs_by_link) * 1e-6
            p99 = max(x["p99_ns"] for x in errs_by_link) * 1e-6
            mx = max(x["max_ns"] for x in errs_by_link) * 1e-6
            mean = sum(x["mean_ns"] * x["count"] for x in errs_by_link) / measured * 1e-6
        else:
            p50 = p99 = mx = mean = math.nan

    received = len(seen)
    missing = tuple((src, q) for src, n in sorted(pub_result["per_src"].items())
                    for q in range(n) if (src, q) not in seen)
    dups = sum(v - 1 for v in seen.values())
    sent = pub_result["sent"]
    span = ((last - first) * 1e-9) if received > 1 else math.nan
    return StressResult(
        links=links, rate=rate, shards=0 if direct else shards, duration=duration,
        direct=direct, payload_bytes=payload_bytes, sent=sent, received=received,
        lost=sent - received - tot["dropped_loss"], duplicates=dups, reordered=reordered,
        throughput=(received / span) if span and span > 0 else math.nan,
        p50_ms=p50, p99_ms=p99, max_ms=mx, mean_ms=mean, measured=measured,
        rss_peak_kb=rss_peak_kb, proxy_stats=proxy_stats, load=load, missing=missing[:50],
        cpu_us_per_msg=(cpu_s / received * 1e6) if (cpu_s is not None and received)
        else math.nan,
        impairments=impairments.to_table(),
        loss_configured=impairments.loss.mean_rate if impairments.loss is not None else 0.0,
        proxy_in=tot["in"], dropped_loss=tot["dropped_loss"],
        proxy_duplicated=tot["duplicated"], error_source=error_source, steal=steal,
    )


def _toml_value(v) -> str:
    """A TOML inline value for the generated scenario (tables, arrays, strings, numbers)."""
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    return repr(float(v)) if isinstance(v, float) else str(v)


def _absolute_traces(profile: Profile) -> dict:
    """The profile's table with trace files made absolute (the scenario lives elsewhere)."""
    from netem.profiles import Sum, Trace

    if isinstance(profile, Trace) and profile.path is not None:
        return {"kind": "trace", "file": str(profile.path.resolve())}
    if isinstance(profile, Sum):
        return {"kind": "sum", "terms": [_absolute_traces(t) for t in profile.terms]}
    return profile.to_table()


def _scenario_toml(links: int, profile: Profile, rate_per_link: float, duration: float,
                   impair: dict | None = None) -> str:
    """The generated scenario: ``links`` links ``obs/k/k+1``, each with ``profile`` and
    the link table keys ``impair`` (``Impairments.to_table()``)."""
    prof = _toml_value(_absolute_traces(profile))
    extra = [f"{k} = {_toml_value(v)}" for k, v in (impair or {}).items()]
    out = ['name = "stress"', "seed = 1", "",
           "[runtime]", f"publish_hz = {max(rate_per_link, 1.0)!r}",
           f"duration = {max(duration, 1.0)!r}", ""]
    for k in range(links):
        out += ["[[links]]", 'kind = "obs"', f"src = {k}", f"dst = {k + 1}",
                f"profile = {prof}", *extra, ""]
    return "\n".join(out)


def run_stress(
    *,
    links: int = 10,
    rate: float = 5000.0,
    payload: int = 100,
    profile: str | Profile = "sin:0.05,0.02,3",
    duration: float = 10.0,
    shards: int = 1,
    warmup: float = 1.0,
    direct: bool = False,
    port: int | None = None,
    ready_timeout: float = 30.0,
    rt_priority: int = 0,
    nice: int = 0,
    spin_us: float | None = None,
    receive: str | None = None,
    jitter=None,
    loss=None,
    duplicate=None,
    ordering=None,
    verbose: bool = False,
) -> StressResult:
    """Run one stress experiment and return its measurements (see the module docstring).

    ``jitter``, ``loss``, ``duplicate`` and ``ordering`` go on every link, in
    any form :func:`parse_impairments` takes (the command line's strings, or
    mappings / specs / numbers); the other arguments are the command line's
    options of the same names.
    """
    from mascore.bus import open_router

    if links < 1:
        raise ConfigError(f"--links: must be >= 1, got {links}")
    if not rate > 0:
        raise ConfigError(f"--rate: must be > 0, got {rate}")
    if not duration > 0:
        raise ConfigError(f"--duration: must be > 0, got {duration}")
    if shards < 1:
        raise ConfigError(f"--shards: must be >= 1, got {shards}")
    if payload < 1 or payload > wire.MAX_PAYLOAD:
        raise ConfigError(f"--payload: must be in 1..{wire.MAX_PAYLOAD}, got {payload}")
    prof = parse_profile_spec(profile) if isinstance(profile, str) else profile
    imp = parse_impairments(jitter=jitter, loss=loss, duplicate=duplicate, ordering=ordering)
    if direct:
        for opt, v in (("jitter", jitter), ("loss", loss), ("duplicate", duplicate),
                       ("ordering", ordering)):
            if v is not None:
                raise ConfigError(f"--{opt}: impairs the proxy's links; not with --direct")
    n_floats = max(1, (payload - 40) // 9)
    payload_bytes = len(wire.pack("stress", "obs", 0, 0, 0, [0.5] * n_floats))
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_id = f"stress{os.getpid()}x{port}"
    epoch_ns = time.time_ns()
    srcs = list(range(links))
    max_delay = prof.bounds(duration + 5.0)[1] + (imp.jitter.bound() if imp.jitter else 0.0)

    arrivals: list[tuple[int, bytes]] = []
    seen_shards: dict[str, dict] = {}
    procs: list[subprocess.Popen] = []
    logs: list = []
    tmp = tempfile.TemporaryDirectory(prefix="netem-stress-")
    old_policy = None
    old_nice = os.getpriority(os.PRIO_PROCESS, 0)
    if nice:
        # The router's and the receiver's threads (this process) inherit it.
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError as exc:
            print(f"netem stress: --nice {nice} not applied ({exc})", file=sys.stderr)
    if rt_priority:
        # The router and the receiver (this process) and the publisher run under
        # SCHED_FIFO too, as the agents would with agentd --rt-priority.
        old_policy = _set_fifo(rt_priority)
    router = open_router(listen=(endpoint,))
    try:
        import zenoh

        from mascore.bus import zenoh_config

        sess = zenoh.open(zenoh_config("client", connect=(endpoint,)))

        def on_arrival(sample) -> None:
            t = time.time_ns()
            arrivals.append((t, sample.payload.to_bytes()))

        def on_stats(sample) -> None:
            import msgpack

            try:
                d = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
                seen_shards[str(d["shard"])] = d
            except Exception:
                pass

        sub_key = f"mas/{run_id}/raw/obs/*" if direct else f"mas/{run_id}/link/obs/**"
        sub = sess.declare_subscriber(sub_key, on_arrival)
        stats_sub = sess.declare_subscriber(f"mas/{run_id}/netem/stats/*", on_stats)
        if not direct:
            scn = pathlib.Path(tmp.name) / "stress.toml"
            scn.write_text(_scenario_toml(links, prof, rate / links, duration, imp.to_table()))
            for k in range(shards):
                log_f = open(pathlib.Path(tmp.name) / f"proxy{k}.log", "w+")
                logs.append(log_f)
                cmd = [sys.executable, "-m", "netem.cli", "run", str(scn), "--run-id", run_id,
                       "--epoch-ns", str(epoch_ns), "--time-scale", "1", "--connect", endpoint,
                       "--shard", f"{k}/{shards}", "--stats-period", "0.5"]
                if rt_priority:
                    cmd += ["--rt-priority", str(rt_priority)]
                if nice:
                    cmd += ["--nice", str(nice)]
                if spin_us is not None:
                    cmd += ["--spin-us", str(spin_us)]
                if receive is not None:
                    cmd += ["--receive", receive]
                procs.append(subprocess.Popen(cmd, stdout=log_f, stderr=subprocess.STDOUT))
            deadline = time.monotonic() + ready_timeout
            want = {f"{k}/{shards}" for k in range(shards)}
            while not want <= set(seen_shards):
                for p, lf in zip(procs, logs):
                    if p.poll() is not None:
                        lf.seek(0)
                        raise RuntimeError(f"netem run exited with {p.returncode}: "
                                           f"{lf.read()[-2000:]}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"proxies not ready after {ready_timeout} s "
                                       f"(seen {sorted(seen_shards)})")
                time.sleep(0.05)
        time.sleep(0.5)  # let the subscriptions propagate through the router
        cpu0 = [_read_cpu_s(p.pid) for p in procs]

        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        start_wall = time.time_ns() + int(1.5e9)  # the child needs time to import and connect
        pub = ctx.Process(target=_publisher, args=(endpoint, run_id, epoch_ns, srcs, rate,
                                                   start_wall, duration, n_floats, q,
                                                   rt_priority, nice))
        pub.start()
        st0 = host_steal()
        pub_result = q.get(timeout=duration + 60.0)
        st1 = host_steal()
        pub.join(timeout=10.0)
        time.sleep(max_delay + 0.5)  # drain: the last messages are still held
        for _ in range(120):  # ... and, behind a backlog, still coming: wait for quiet
            n = len(arrivals)
            time.sleep(0.5)
            if len(arrivals) == n:
                break
        rss = tuple(v for v in (_read_hwm_kb(p.pid) for p in procs) if v is not None)
        cpu1 = [_read_cpu_s(p.pid) for p in procs]
        cpu_s = sum(b - a for a, b in zip(cpu0, cpu1) if a is not None and b is not None)
        sub.undeclare()
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        # Each proxy publishes its final stats as it stops; the loss accounting uses them.
        deadline = time.monotonic() + 3.0
        while (not all(d.get("final") for d in seen_shards.values())
               and time.monotonic() < deadline):
            time.sleep(0.05)
        stats_sub.undeclare()
        sess.close()
        if verbose:
            for lf in logs:
                lf.seek(0)
                sys.stdout.write(lf.read())
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for lf in logs:
            lf.close()
        router.close()
        tmp.cleanup()
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, old_nice)
            except OSError:
                pass
        if old_policy is not None:
            try:
                os.sched_setscheduler(0, old_policy, os.sched_param(0))
            except OSError:
                pass

    warm_ns = int(warmup * 1e9) + (start_wall - epoch_ns)
    return analyse(
        arrivals, pub_result, seen_shards, profile=prof, impairments=imp, epoch_ns=epoch_ns,
        warm_ns=warm_ns, direct=direct, links=links, rate=rate, shards=shards,
        duration=duration, payload_bytes=payload_bytes, rss_peak_kb=rss,
        cpu_s=cpu_s if procs else None, load=os.getloadavg(), steal=steal_fraction(st0, st1))


def add_stress_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--links", type=int, default=10, help="number of links (default 10)")
    p.add_argument("--rate", type=float, default=5000.0,
                   help="messages per second, all links together (default 5000)")
    p.add_argument("--payload", type=int, default=100, help="payload size in bytes (approx.)")
    p.add_argument("--profile", default="sin:0.05,0.02,3",
                   help="delay: constant:V | sin:OFF,AMP,OMEGA[,PHASE] | cos:... | JSON table "
                        "(scenario seconds; default sin:0.05,0.02,3)")
    p.add_argument("--jitter", default=None, metavar="JSON",
                   help='jitter on every link, a link-table jitter as JSON, e.g. '
                        '\'{"dist": "normal", "scale": 0.002}\' (scenario seconds)')
    p.add_argument("--loss", default=None, metavar="JSON",
                   help='loss on every link, a link-table loss as JSON, e.g. '
                        '\'{"model": "bernoulli", "p": 0.1}\' or '
                        '\'{"model": "gilbert", "p_gb": 0.01, "p_bg": 0.3}\'')
    p.add_argument("--duplicate", default=None, metavar="P",
                   help="probability that a message is released twice (every link)")
    p.add_argument("--ordering", default=None, metavar="exact|fifo",
                   help="the links' ordering (default exact)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of traffic")
    p.add_argument("--shards", type=int, default=1, help="proxy processes (split by receiver)")
    p.add_argument("--warmup", type=float, default=1.0,
                   help="seconds left out of the error percentiles")
    p.add_argument("--budget-p99-ms", type=float, default=1.0)
    p.add_argument("--budget-p50-ms", type=float, default=None)
    p.add_argument("--direct", action="store_true",
                   help="no proxy: measure plain Zenoh pub/sub latency")
    p.add_argument("--port", type=int, default=None, help="router port (default: a free one)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="P",
                   help="SCHED_FIFO priority P for the proxies, router, publisher, receiver")
    p.add_argument("--nice", type=int, default=0, metavar="N",
                   help="nice value for the proxies, router, publisher, receiver")
    p.add_argument("--spin-us", type=float, default=None, metavar="US",
                   help="the proxies' --spin-us (default: netem run's)")
    p.add_argument("--receive", choices=("channel", "callback"), default=None,
                   help="the proxies' --receive (default: netem run's)")
    p.add_argument("--json", action="store_true", help="print the result as JSON too")


def stress_main_from_args(args: argparse.Namespace) -> int:
    res = run_stress(links=args.links, rate=args.rate, payload=args.payload,
                     profile=args.profile, duration=args.duration, shards=args.shards,
                     warmup=args.warmup, direct=args.direct, port=args.port,
                     rt_priority=args.rt_priority, spin_us=args.spin_us,
                     receive=args.receive, nice=args.nice, jitter=args.jitter,
                     loss=args.loss, duplicate=args.duplicate, ordering=args.ordering,
                     verbose=args.verbose)
    print(res.report())
    for shard, d in sorted(res.proxy_stats.items()):
        tot = {k: sum(s[k] for s in d["links"].values())
               for k in ("in", "out", "dropped_loss", "duplicated", "dropped_overflow",
                         "reordered", "malformed")}
        print(f"  proxy {shard}: " + ", ".join(f"{k} {v}" for k, v in tot.items()))
    if args.json:
        d = {k: v for k, v in res.__dict__.items() if k != "proxy_stats"}
        d["missing_copies"] = res.missing_copies
        print(json.dumps(d))
    ok = res.ok(args.budget_p99_ms, args.budget_p50_ms)
    verdict = "within" if ok else "BROKEN:"
    print(f"budget p99 <= {args.budget_p99_ms:g} ms"
          + (f", p50 <= {args.budget_p50_ms:g} ms" if args.budget_p50_ms is not None else "")
          + f", no unexpected loss: {verdict} {'ok' if ok else 'see above'}")
    return 0 if ok else 1
