"""The release scheduler: (message, send time) -> release time, per link.  Pure; clock injected.

A message sent at scenario time ``t_s`` on link ``j -> i`` is released at
``t_s + tau_ji(t_s) + jitter`` (the total delay clipped at 0).  The scheduler
never reads a clock: every call passes the current scenario time, so the same
object drives the real-time proxy (``now`` from the wall clock) and the
offline simulation (``now`` from the simulation loop).

API
---
``Scheduler(links, rate_hz=100.0, horizon=None, grid_ns=None, grid_offset_ns=0, faults=())``
    ``links`` an iterable of :class:`scenario.links.LinkSpec`; ``rate_hz`` the
    message rate per link, in messages per scenario second, used only to size
    the default queue limits (:meth:`LinkSpec.resolved_queue_limit`);
    ``grid_ns`` the release grid of ``paper`` links (default ``1e9 / rate_hz``),
    its instants ``grid_offset_ns + k grid_ns``; ``faults`` the scenario's
    fault schedule (:mod:`scenario.faults`, checked), applied as below.
``add_fault(fault)``
    Add one fault to the schedule while running (the admin op ``fault``).
``offer(link, payload, send_t_ns, now_ns) -> list[Release]``
    Accept one message on link ``link`` (its name, e.g. ``"obs/2/4"``).
    ``payload`` is opaque (bytes, or any object the caller wants back).
    Returns the releases scheduled for it: ``[]`` when it was lost or dropped
    on overflow, one, or two when duplicated.  Raises ``KeyError`` for an
    unknown link.
``due(now_ns) -> list[Release]``
    Pop every release whose time is ``<= now_ns``, in release order (ties in
    the order they were offered).  Each :class:`Release` is a named tuple
    ``(release_ns, link, payload)``.
``next_release_ns() -> int | None``
    The earliest pending release time, or None when nothing is held.
``note_release(link, release_ns, actual_ns)``
    Record when a release actually happened (the proxy calls it after
    publishing) for the target-versus-achieved error statistics.
``count_malformed(link, reason)``
    Count a rejected input message against a link.
``set_profile(link, profile, now_ns=None)`` / ``replace_link(spec, reseed=False, now_ns=None)``
    Reconfigure while running: new messages use the new profile (or the whole
    new spec: ordering, jitter, loss, duplication, queue limit); messages
    already held keep their release times and counters are kept.
    ``replace_link`` restarts the link's random streams from the new seed when
    the seed changes or ``reseed`` is true, and otherwise continues them.
``stats() -> dict[str, dict]``
    Per link counters ``in, out, dropped_loss, dropped_overflow, malformed,
    duplicated, reordered, held, queue_limit``, the fault counters
    ``fault_dropped, burst_lost, lost_in_restart, down_dropped`` and
    release-error statistics.

Semantics
---------
A ``network`` link releases each message at its own target (above).  A
``paper`` link keeps the samples it was offered (by send time) and releases on
a grid instead: at every grid instant ``g`` (multiples of ``grid_ns``, the
publish period in scenario time) it looks up the sample with the latest send
time ``<= g - tau(g)`` and releases it when it differs from the one it
released last.  The grid may be offset (``grid_offset_ns``): the drivers put it
half a tick after the agents' publication ticks, so that a release reaches the
receiver by its next tick in real time as in the offline simulation, instead of
racing the tick it coincides with.  That is the paper's ``xi_j(t - tau(t))`` sampled on the grid:
the delivered send time lies in ``(g - tau(g) - P, g - tau(g)]`` for samples
sent every ``P``, and it goes *backwards* where ``t - tau(t)`` does (link
2 -> 4); such a release is counted as ``backwards``.  The samples a future grid
instant could still select are kept (``t_s >= g - max tau``, plus the one
before), the rest dropped; ``held`` counts them.

Faults
------
The rule of :mod:`scenario.faults` (its docstring), in scenario ns as everything
here.  A full cut (outage, partition, a loss burst with ``p = 1``, a kill of
the router) drops a message sent inside it (``offer``) and one whose release
falls inside it (``due``), counted as ``fault_dropped``.  On a ``paper`` link a
sample sent inside a cut is not kept, and a grid instant inside a cut releases
nothing: the sample it selects counts as released (it never leaves later), so
after the cut the link resumes once ``g - tau(g)`` has passed the cut's end.  A
loss burst draws one uniform per message sent inside it from the link's burst
stream (:func:`netem.faultplan.burst_stream`) and drops it below ``p``
(``burst_lost``).  A dropped message still takes the link's own loss,
duplication and jitter draws, so a fault changes only the messages it covers.
A profile change makes ``tau`` piecewise (:func:`scenario.profiles.with_changes`),
evaluated where each semantics evaluates it.  A kill of netem (the offline
simulation's: the live one is a real process): at its instant everything held
is lost (``lost_in_restart``: the heap and the paper links' samples), every
offer until it is back is dropped (``down_dropped``), and then the links start
afresh, random streams restarted from their seeds, as a restarted netem's.  The
down and up instants are applied by ``due`` and ``offer`` at the first call at
or after them (``due`` first returns what was due before a kill).

Ordering policies
-----------------
``exact``
    Each message is released at its own target time, so a message may overtake
    one sent before it (on the paper's link 2 -> 4, ``tau = 6 + 4 sin 2t``
    decreases faster than time advances: ``d tau / dt`` reaches -8).
``fifo``
    A message is never released before the previous message offered on the
    same link: release = ``max(target, previous release)``.

A message is counted as ``reordered`` when its release time is earlier than
that of a message offered before it on the same link (it overtakes).  Under
``fifo`` this never happens.

Bounded memory: each link holds at most ``queue_limit`` messages; a message
offered to a full link is dropped (tail drop) and counted as
``dropped_overflow``.

Cost: one ``heapq`` push and pop per message plus one ``tau`` evaluation:
about 3 microseconds per message (offer and release) in CPython 3.11, so the
paper's 400 s run (400k messages) takes about 1.2 s (``bench/bench_netem.py
--scheduler-only``).

Length: over the project's ~400-line guide because both semantics (per-message
releases on a heap, grid releases of kept samples) share one release order, one
set of counters, the faults and the reconfiguration API; split, they would race
each other.  The release-error statistics are :mod:`netem.errorstats`, the
faults' windows and streams :mod:`netem.faultplan`.
"""

from __future__ import annotations

import math
from bisect import bisect_right, insort
from heapq import heappop, heappush
from typing import Any, Iterable, NamedTuple

from netem.errorstats import ErrorStats, finish_stats
from netem.faultplan import NEVER_NS, burst_stream, inside, to_ns
from scenario.faults import Fault, kind_of, link_cuts
from netem.impair import Impairment
from scenario.links import DEFAULT_RATE_HZ, LinkSpec
from scenario.profiles import Profile, with_changes

__all__ = ["Scheduler", "Release", "LinkState", "ErrorStats", "finish_stats", "FAULT_COUNTERS"]

#: The per-link counters of faults (in :meth:`Scheduler.stats` beside the others).
FAULT_COUNTERS = ("fault_dropped", "burst_lost", "lost_in_restart", "down_dropped")


class Release(NamedTuple):
    """One scheduled release: scenario ns, link name, the caller's payload."""

    release_ns: int
    link: str
    payload: Any


_tnew = tuple.__new__  # builds a Release without the NamedTuple constructor's overhead


class LinkState:
    """The scheduler's mutable state for one link (counters included)."""

    __slots__ = ("spec", "name", "profile_tau", "imp", "fifo", "limit", "held", "last_release",
                 "n_in", "n_out", "dropped_loss", "dropped_overflow", "malformed",
                 "malformed_by_reason", "duplicated", "reordered", "error",
                 "paper", "hist_t", "hist_p", "last_sent", "keep_ns", "backwards",
                 "faulty", "cuts", "bursts", "burst_u", "changes", "fault_dropped",
                 "burst_lost", "lost_in_restart", "down_dropped",
                 "last_target", "late_in", "late_in_ns", "late_in_max_ns")

    def __init__(self, spec: LinkSpec, limit: int) -> None:
        self.spec = spec
        self.name = spec.name
        self.profile_tau = spec.profile.compile()
        self.imp = Impairment(spec)
        self.fifo = spec.ordering == "fifo"
        self.limit = limit
        self.held = 0
        self.last_release = -(2**62)
        self.n_in = 0
        self.n_out = 0
        self.dropped_loss = 0
        self.dropped_overflow = 0
        self.malformed = 0
        self.malformed_by_reason: dict[str, int] = {}
        self.duplicated = 0
        self.reordered = 0
        self.error = ErrorStats()
        # paper semantics: the samples by send time, the one released last
        self.paper = spec.semantics == "paper"
        self.hist_t: list[int] = []
        self.hist_p: list[Any] = []
        self.last_sent = -(2**62)
        self.keep_ns = 0
        self.backwards = 0
        # faults: full cuts (a, b) and loss bursts (a, b, p) in scenario ns, profile changes
        self.faulty = False                 # a cut or a burst: the offer's slow path
        self.cuts: list[tuple[int, int]] = []
        self.bursts: list[tuple[int, int, float]] = []
        self.burst_u = None
        self.changes: list[tuple[float, Profile]] = []
        self.fault_dropped = 0
        self.burst_lost = 0
        self.lost_in_restart = 0
        self.down_dropped = 0
        # arrivals after the release instant that should have carried them
        self.last_target = -(2**62)         # paper: g - tau(g) at the last grid instant
        self.late_in = 0
        self.late_in_ns = 0                 # the delay they added (scenario ns)
        self.late_in_max_ns = 0

    def note_late(self, added_ns: int) -> None:
        """One message that arrived after the instant that should have released it."""
        self.late_in += 1
        self.late_in_ns += added_ns
        if added_ns > self.late_in_max_ns:
            self.late_in_max_ns = added_ns

    def counters(self) -> dict:
        return {
            "in": self.n_in, "out": self.n_out, "dropped_loss": self.dropped_loss,
            "dropped_overflow": self.dropped_overflow, "malformed": self.malformed,
            "malformed_by_reason": dict(self.malformed_by_reason),
            "duplicated": self.duplicated, "reordered": self.reordered,
            "backwards": self.backwards, "held": self.held, "queue_limit": self.limit,
            "fault_dropped": self.fault_dropped, "burst_lost": self.burst_lost,
            "lost_in_restart": self.lost_in_restart, "down_dropped": self.down_dropped,
            "late_in": self.late_in, "late_in_added_s": self.late_in_ns * 1e-9,
            "late_in_max_ms": self.late_in_max_ns * 1e-6,
        }

    def as_dict(self) -> dict:
        d = self.counters()
        d["error"] = self.error.as_dict()
        return d

    def snapshot(self) -> tuple[dict, "ErrorStats"]:
        """Counters now and a copy of the error stats (whose percentiles cost a sort)."""
        return self.counters(), self.error.copy()


class Scheduler:
    """Per-link release scheduling on one heap.  See the module docstring."""

    def __init__(self, links: Iterable[LinkSpec], *, rate_hz: float = DEFAULT_RATE_HZ,
                 horizon: float | None = None, grid_ns: int | None = None,
                 grid_offset_ns: int = 0, faults: Iterable[Fault] = ()) -> None:
        self.rate_hz = float(rate_hz)
        self.horizon = horizon
        self.grid_ns = int(grid_ns if grid_ns is not None else round(1e9 / self.rate_hz))
        if self.grid_ns <= 0:
            raise ValueError(f"grid_ns must be positive, got {self.grid_ns}")
        self.grid_offset_ns = int(grid_offset_ns)
        if not 0 <= self.grid_offset_ns < self.grid_ns:
            raise ValueError(f"grid_offset_ns must be in [0, grid_ns), got {grid_offset_ns}")
        self._links: dict[str, LinkState] = {}
        for spec in links:
            if spec.name in self._links:
                raise ValueError(f"duplicate link {spec.name}")
            st = LinkState(spec, spec.resolved_queue_limit(self.rate_hz, horizon))
            st.keep_ns = self._keep_ns(spec)
            self._links[spec.name] = st
        self._heap: list[tuple[int, int, LinkState, Any]] = []
        self._n = 0  # tie-breaker: offer order
        self._paper = [st for st in self._links.values() if st.paper]
        self._grid_next: int | None = None  # the next grid instant, once a paper link has data
        # faults: the schedule, netem's own down/up instants, what was due before one
        self.faults: list[Fault] = []
        self._events: list[tuple[int, int, bool]] = []   # (t_ns, order, True = down)
        self._ev_ns = NEVER_NS
        self._down = 0                       # > 0 while netem is down (kill of netem)
        self._carry: list[Release] = []
        for f in faults:
            self.add_fault(f)

    def _keep_ns(self, spec: LinkSpec) -> int:
        """How far back a paper link's grid can still look: its largest delay plus a period."""
        return int(spec.max_delay(self.horizon) * 1e9) + 2 * self.grid_ns

    # ------------------------------------------------------------------ queries

    @property
    def links(self) -> dict[str, LinkSpec]:
        """Current link specs by name."""
        return {n: s.spec for n, s in self._links.items()}

    def link(self, name: str) -> LinkSpec:
        return self._links[name].spec

    def state(self, name: str) -> LinkState:
        return self._links[name]

    def __len__(self) -> int:
        """Messages held (all links)."""
        return len(self._heap)

    def next_release_ns(self) -> int | None:
        h = self._heap
        nxt = h[0][0] if h else None
        g = self._grid_next
        if g is not None and (nxt is None or g < nxt):
            nxt = g
        if self._carry and (nxt is None or self._carry[0].release_ns < nxt):
            return self._carry[0].release_ns
        return nxt

    # ------------------------------------------------------------------ faults

    def add_fault(self, fault: Fault) -> tuple[str, ...]:
        """Apply one fault of the schedule (checked: :func:`scenario.faults.check_faults`).

        Outage, partition and loss burst: the windows of the links of this
        scheduler that it names (another shard's links are left to it);
        profile: the links' delays change at ``at`` (:func:`scenario.profiles.with_changes`);
        ``kill`` of ``router``: every link is cut for ``[at, at + down)``;
        ``kill`` of ``netem``: at ``at`` everything held is lost
        (``lost_in_restart``), offers are dropped until ``at + down``
        (``down_dropped``) and the links then start afresh (random streams from
        their seeds, no history), as a restarted netem does; ``kill`` of an agent is
        the agents' driver's and does nothing here.

        Returns
        -------
        tuple of str
            The links of this scheduler that the fault affects (all of them for
            a kill of netem or the router, none for an agent's).
        """
        self.faults.append(fault)
        if kind_of(fault).applies == "supervisor":    # a process fault: netem, router down
            roles = fault.roles
            if "router" in roles:
                a, b = fault.router_window
                for st in self._links.values():
                    self._add_cut(st, to_ns(a), to_ns(b))
            if "netem" in roles:
                for t, down in ((fault.start, True), (fault.stop, False)):
                    if not math.isinf(t):
                        insort(self._events, (to_ns(t), len(self.faults) * 2 + (not down), down))
                self._ev_ns = self._events[0][0]
            if not {"router", "netem"} & set(roles):
                return ()
            return tuple(self._links)
        mine = tuple(n for n in fault.links if n in self._links)
        for name in mine:
            st = self._links[name]
            if fault.kind == "profile":
                st.changes.append((fault.start, fault.profile))
                self._set_delay(st)
                continue
            for a, b, p in link_cuts((fault,), name):
                if p >= 1.0:
                    self._add_cut(st, to_ns(a), to_ns(b))
                else:
                    st.bursts.append((to_ns(a), to_ns(b), p))
                    if st.burst_u is None:
                        st.burst_u = burst_stream(st.spec.seed)
                    st.faulty = True
        return mine

    @staticmethod
    def _add_cut(st: LinkState, a: int, b: int) -> None:
        st.cuts.append((a, b))
        st.faulty = True

    def _fault_drop(self, st: LinkState, send_t_ns: int) -> bool:
        """Drop a message sent during a cut or lost in a burst; counted.

        The link's own loss, duplication and jitter draws of a dropped message
        are still made, so that the faults change only the messages they cover.
        """
        cut = inside(st.cuts, send_t_ns)
        lost = False
        if st.bursts:
            p = max((p for a, b, p in st.bursts if a <= send_t_ns < b), default=None)
            if p is not None:      # one draw per message sent inside a burst
                lost = st.burst_u.next() < p
        if cut:
            st.fault_dropped += 1
        elif lost:
            st.burst_lost += 1
        else:
            return False
        imp = st.imp
        if imp.active and not imp.lost() and not st.paper:
            for _ in range(2 if imp.duplicated() else 1):
                imp.jitter()
        return True

    def _advance(self, now_ns: int) -> None:
        """Apply netem's down and up instants up to ``now_ns`` (kill of netem)."""
        ev = self._events
        while ev and ev[0][0] <= now_ns:
            t, _, down = ev.pop(0)
            self._carry.extend(self._due_upto(t - 1))   # what left before the kill
            if down:
                self._down += 1
                self._heap.clear()
                for st in self._links.values():
                    st.lost_in_restart += st.held
                    st.held = 0
                    st.hist_t.clear()
                    st.hist_p.clear()
            else:
                self._down = max(0, self._down - 1)
                if not self._down:   # a restarted netem: the streams from the seeds
                    for st in self._links.values():
                        st.imp = Impairment(st.spec)
                        if st.burst_u is not None:
                            st.burst_u = burst_stream(st.spec.seed)
                        st.last_release = st.last_sent = st.last_target = -(2**62)
        self._ev_ns = ev[0][0] if ev else NEVER_NS

    # ------------------------------------------------------------------ core

    def offer(self, link: str, payload: Any, send_t_ns: int, now_ns: int) -> list[Release]:
        """Schedule one message; see the module docstring."""
        st = self._links[link]
        st.n_in += 1
        if now_ns >= self._ev_ns:
            self._advance(now_ns)
        if self._down:
            st.down_dropped += 1
            return []
        if st.faulty and self._fault_drop(st, send_t_ns):
            return []
        imp = st.imp
        if st.paper:
            ts = st.hist_t
            # the usual sample: newer than every one held, room for it, not late, grid running
            if (ts and send_t_ns > ts[-1] and len(ts) < st.limit and not imp.active
                    and not st.last_sent < send_t_ns <= st.last_target
                    and self._grid_next is not None):
                ts.append(send_t_ns)
                st.hist_p.append(payload)
                st.held = len(ts)
                return []
            return self._offer_paper(st, payload, send_t_ns, now_ns)
        if not imp.active:  # fast path: no loss, jitter or duplication
            if st.held >= st.limit:
                st.dropped_overflow += 1
                return []
            d = st.profile_tau(send_t_ns * 1e-9)
            rel = send_t_ns + int(d * 1e9)
            if rel < now_ns:
                st.note_late(now_ns - rel)
            last = st.last_release
            if rel < last:
                if st.fifo:
                    rel = last
                else:
                    st.reordered += 1
            else:
                st.last_release = rel
            st.held += 1
            self._n += 1
            heappush(self._heap, (rel, self._n, st, payload))
            return [_tnew(Release, (rel, link, payload))]
        if imp.lost():
            st.dropped_loss += 1
            return []
        copies = 2 if imp.duplicated() else 1
        out: list[Release] = []
        tau = st.profile_tau(send_t_ns * 1e-9)
        for c in range(copies):
            if st.held >= st.limit:
                st.dropped_overflow += 1
                break
            d = tau + imp.jitter()
            rel = send_t_ns + (int(d * 1e9) if d > 0.0 else 0)
            if rel < now_ns and c == 0:
                st.note_late(now_ns - rel)
            last = st.last_release
            if rel < last:
                if st.fifo:
                    rel = last
                elif c == 0:
                    st.reordered += 1
            else:
                st.last_release = rel
            if c == 1:
                st.duplicated += 1
            st.held += 1
            self._n += 1
            heappush(self._heap, (rel, self._n, st, payload))
            out.append(_tnew(Release, (rel, link, payload)))
        return out

    def _offer_paper(self, st: LinkState, payload: Any, send_t_ns: int,
                     now_ns: int) -> list[Release]:
        """Keep a sample of a paper link (by send time); it is released on the grid."""
        if st.imp.active and st.imp.lost():
            st.dropped_loss += 1
            return []
        ts = st.hist_t
        if ts and send_t_ns <= ts[-1]:
            k = bisect_right(ts, send_t_ns)
            if k and ts[k - 1] == send_t_ns:
                st.duplicated += 1          # the same sample again: nothing new to hold
                return []
            ts.insert(k, send_t_ns)
            st.hist_p.insert(k, payload)
        else:
            ts.append(send_t_ns)
            st.hist_p.append(payload)
        if len(ts) > st.limit:              # bounded memory: the oldest goes first
            del ts[0], st.hist_p[0]
            st.dropped_overflow += 1
        st.held = len(ts)
        if st.last_sent < send_t_ns <= st.last_target:
            self._late_paper(st, send_t_ns)
        if self._grid_next is None:          # the first grid instant at or after now
            g, off = self.grid_ns, self.grid_offset_ns
            self._grid_next = off + -(-(now_ns - off) // g) * g
        return []

    def _late_paper(self, st: LinkState, send_t_ns: int) -> None:
        """A paper sample that arrived after a grid instant that would have released it
        (newer than what that instant released, and old enough for it): the grid
        instants it missed, each a publication period of staleness, count as late."""
        step = self.grid_ns
        g = (self._grid_next or 0) - step          # the last grid instant processed
        missed = 1
        # walk back to the first instant that could have taken it (a few at most)
        while missed < 64:
            h = g - missed * step
            if h - int(st.profile_tau(h * 1e-9) * 1e9) < send_t_ns:
                break
            missed += 1
        st.note_late(missed * step)

    def _grid(self, g: int, out: list) -> None:
        """The releases of every paper link at grid instant ``g``."""
        t = g * 1e-9
        append = out.append
        for st in self._paper:
            ts = st.hist_t
            if not ts:
                continue
            target = g - int(st.profile_tau(t) * 1e9)
            st.last_target = target
            k = bisect_right(ts, target) - 1
            if k >= 0:
                sent = ts[k]
                last = st.last_sent
                if sent != last:
                    st.last_sent = sent
                    if st.faulty and inside(st.cuts, g):
                        st.fault_dropped += 1      # due inside a cut: it never leaves
                    else:
                        if sent < last:
                            st.backwards += 1
                        st.n_out += 1
                        append(_tnew(Release, (g, st.name, st.hist_p[k])))
            # drop what no later grid instant can select (keep the one before the cut):
            # bisect_right(ts, g - keep) - 1 > 0 exactly when ts[1] <= g - keep
            old = g - st.keep_ns
            if len(ts) > 1 and ts[1] <= old:
                if len(ts) > 2 and ts[2] <= old:
                    cut = bisect_right(ts, old) - 1
                    del ts[:cut], st.hist_p[:cut]
                else:                              # the usual case: one sample is too old
                    del ts[0], st.hist_p[0]
                st.held = len(ts)

    def due(self, now_ns: int) -> list[Release]:
        """Pop every release due at or before ``now_ns``, in release order."""
        if now_ns >= self._ev_ns:
            self._advance(now_ns)
        if self._carry:
            out, self._carry = self._carry, []
            out.extend(self._due_upto(now_ns))
            return out
        return self._due_upto(now_ns)

    def _due_upto(self, now_ns: int) -> list[Release]:
        g = self._grid_next
        if g is not None and g <= now_ns:
            return self._due_with_grid(now_ns)
        h = self._heap
        if not h or h[0][0] > now_ns:
            return []
        out: list[Release] = []
        self._pop(now_ns, out)
        return out

    def _pop(self, until_ns: int, out: list) -> None:
        """Pop the heap's releases due by ``until_ns`` into ``out`` (a cut drops them)."""
        h = self._heap
        append = out.append
        while h and h[0][0] <= until_ns:
            rel, _, st, payload = heappop(h)
            st.held -= 1
            if st.faulty and inside(st.cuts, rel):
                st.fault_dropped += 1           # due inside a cut: it never leaves
                continue
            st.n_out += 1
            append(_tnew(Release, (rel, st.name, payload)))

    def _due_with_grid(self, now_ns: int) -> list[Release]:
        out: list[Release] = []
        g = self._grid_next
        step = self.grid_ns
        while g <= now_ns:
            self._pop(g, out)       # network releases before this grid instant
            self._grid(g, out)
            g += step
        self._grid_next = g
        self._pop(now_ns, out)
        return out

    def note_release(self, link: str, release_ns: int, actual_ns: int) -> None:
        """Record the achieved release time of a message (error = actual - target)."""
        self._links[link].error.add(actual_ns - release_ns)

    def count_malformed(self, link: str, reason: str) -> None:
        st = self._links[link]
        st.malformed += 1
        st.malformed_by_reason[reason] = st.malformed_by_reason.get(reason, 0) + 1

    # ------------------------------------------------------------------ reconfiguration

    def set_profile(self, link: str, profile: Profile, *, now_ns: int | None = None) -> LinkSpec:
        """Give ``link`` a new delay profile for messages offered from now on.

        With ``now_ns`` (scenario ns), the profile faults of the link at or
        before it are superseded by the new profile; later ones still change
        it at their time.  Without, every profile fault still applies.
        """
        st = self._links[link]
        st.spec = st.spec.replace(profile=profile)
        self._set_delay(st, now_ns)
        return st.spec

    def _set_delay(self, st: LinkState, now_ns: int | None = None) -> None:
        """The link's delay: its profile, changed at its profile faults' instants."""
        if now_ns is not None:
            st.changes = [(a, p) for a, p in st.changes if to_ns(a) > now_ns]
        prof = with_changes(st.spec.profile, st.changes)
        st.profile_tau = prof.compile()
        whole = st.spec.replace(profile=prof)
        st.limit = whole.resolved_queue_limit(self.rate_hz, self.horizon)
        st.keep_ns = max(st.keep_ns, self._keep_ns(whole))

    def replace_link(self, spec: LinkSpec, *, reseed: bool = False,
                     now_ns: int | None = None) -> LinkSpec:
        """Replace a link's whole spec (same name) for messages offered from now on.

        Parameters
        ----------
        spec : LinkSpec
            The new spec; its name must be that of a link of this scheduler.
        reseed : bool
            Restart the link's random streams from ``spec.seed`` even when the
            seed is unchanged.  They restart anyway when the seed changes;
            otherwise they go on where they were (see below).
        now_ns : int, optional
            As for :meth:`set_profile`: the profile faults it supersedes.

        Returns
        -------
        LinkSpec
            ``spec``.

        Notes
        -----
        Counters and release-error statistics are kept.  Messages already held
        keep their release times and stay queued, whatever the new ordering or
        queue limit: a smaller limit only refuses new messages until enough
        have been released.  Switching ``exact`` -> ``fifo`` makes new messages
        wait behind the latest release scheduled so far; ``fifo`` -> ``exact``
        lets new messages overtake held ones (counted as ``reordered``).

        Without a reseed the loss, duplication and jitter generators are kept,
        so the draws continue the same streams: the uniforms already drawn for
        loss and duplication are used as they are, and so are the jitter
        samples when the jitter distribution is unchanged; with a new jitter
        distribution the samples drawn in advance for the old one are dropped
        and the next ones come from the same generator.  The Gilbert-Elliott
        state is kept too (a reseed starts it in the good state).
        """
        st = self._links[spec.name]
        old = st.spec
        st.spec = spec
        st.fifo = spec.ordering == "fifo"
        self._set_delay(st, now_ns if spec.profile != old.profile else None)
        if reseed or spec.seed != old.seed:
            st.imp = Impairment(spec)
            if st.burst_u is not None:
                st.burst_u = burst_stream(spec.seed)
        elif (old.jitter, old.loss, old.duplicate) != (spec.jitter, spec.loss, spec.duplicate):
            st.imp = _continue_streams(st.imp, spec)
        return spec

    # ------------------------------------------------------------------ stats

    def stats(self) -> dict[str, dict]:
        return {n: s.as_dict() for n, s in self._links.items()}

    def stats_snapshot(self) -> dict[str, tuple[dict, ErrorStats]]:
        """Cheap copies for :func:`finish_stats`: take them under a lock, finish outside it."""
        return {n: s.snapshot() for n, s in self._links.items()}

    def totals(self) -> dict[str, int]:
        keys = ("n_in", "n_out", "dropped_loss", "dropped_overflow", "malformed", "duplicated",
                "reordered", "held") + FAULT_COUNTERS
        names = ("in", "out", "dropped_loss", "dropped_overflow", "malformed", "duplicated",
                 "reordered", "held") + FAULT_COUNTERS
        return {nm: sum(getattr(s, k) for s in self._links.values()) for k, nm in zip(keys, names)}


def _continue_streams(old: Impairment, spec: LinkSpec) -> Impairment:
    """An :class:`Impairment` for ``spec`` that goes on drawing from ``old``'s generators."""
    return old.continued(spec)
