"""The followers of one state layout stepped together: :meth:`Follower.step`, batched.

The offline simulation (:mod:`agentd.simulate`) runs every follower on the same
clock, so it steps the followers that share a :class:`~agentd.state.StateLayout`
together: their state vectors are the rows of one matrix ``S``, and the
products of the tick are one batched ``numpy.matmul`` per group instead of one
``dot`` per agent.  A batched ``matmul`` of a stack of matrices with a stack of
vectors makes, per agent, the same ``cblas_dgemv`` call as the agent's own
``M.dot(s)`` (same routine, sizes and operands), so the results are the same
bits; ``tests/agentd/test_lockstep.py`` checks every output of a run against
the agent-by-agent driver.

What a tick does, against :meth:`Follower.step`:

* each arrived message is merged as it is delivered, by ``_merge``'s rule
  (:meth:`Lockstep.merge`: the freshest or latest delivered sample per link,
  predicted to ``t`` with the agent's own ``e^{A0 age}``; the state's ``s`` is
  its row of ``S``);
* the command ``u = [K1 K2] [x; xi]`` is computed on publish ticks only, for
  the whole group (it is published there; between them nobody reads it, and
  the last tick's is computed for the final state);
* the staleness of each in-link (``age > max_age``) is not tested every tick:
  for a held sample it is a suffix of ticks (the test is monotone in ``t``),
  so the first stale tick is found once per sample and the counts are settled
  when the sample changes and at the end;
* telemetry is not built as a dict per tick: the publish tick's ``[x, xi]``,
  ``u``, ``u_applied``, sample send times and stale flags are kept in arrays,
  and :meth:`Lockstep.traces` derives the series (``y = C x`` by the same
  product per row, ages ``t - t_send`` by the same float operations);
* the advance ``s(t + dt) = M s(t)`` is one batched product with each agent's
  cached tick matrix (:meth:`Follower._tick_matrix`); a tick split by a
  disturbance switch uses the agent's own ``_split_plant`` for the plant.

Agents that are killed and caught up (:mod:`agentd.recovery`) are not stepped
here: the simulation runs such scenarios agent by agent.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from agentd.model import Follower
from agentd.state import AgentState, StateLayout

__all__ = ["Lockstep", "NEVER", "group_by_layout"]

#: A tick index no run reaches (a sample that never gets stale).
NEVER = 2 ** 62

_OFF, _ON, _SPLIT = 0, 1, 2


def group_by_layout(agents: Sequence[Follower]) -> list[list[int]]:
    """Indices of ``agents`` grouped by state layout, groups in order of first member."""
    groups: dict[StateLayout, list[int]] = {}
    for j, a in enumerate(agents):
        groups.setdefault(a.layout, []).append(j)
    return list(groups.values())


def _first_true(pred, lo: int, hi: int) -> int:
    """Smallest ``k`` in ``[lo, hi]`` with ``pred(k)`` for a monotone ``pred`` (``hi`` if none)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if pred(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo


def mode_segments(agent: Follower, dt_ns: int, n_ticks: int) -> list[tuple[int, int]]:
    """``[(k_from, mode)]``: the branch of ``Follower.step``'s advance per tick.

    ``mode`` is off (disturbance map not applied), on, or split (the tick holds
    a switch time).  The branch's tests are monotone in ``t``, so the modes
    change only where one of them changes; those ticks are found by bisection
    with the step's own expressions.
    """
    on, off, dt = agent._d_on, agent._d_off, agent.dt
    tol = 1e-9 * dt

    def t_of(k):
        return k * dt_ns * 1e-9

    def mode(k):
        t = t_of(k)
        t1 = t + dt
        if t1 <= on + tol or t >= off - tol:
            return _OFF
        if t >= on - tol and t1 <= off + tol:
            return _ON
        return _SPLIT

    if math.isinf(on):
        return [(0, _OFF)]
    preds = (lambda k: not (t_of(k) + dt <= on + tol), lambda k: t_of(k) >= off - tol,
             lambda k: t_of(k) >= on - tol, lambda k: not (t_of(k) + dt <= off + tol))
    cuts = sorted({0, *(_first_true(p, 0, n_ticks) for p in preds)} - {n_ticks})
    segs: list[tuple[int, int]] = []
    for c in cuts:
        m = mode(c)
        if not segs or segs[-1][1] != m:
            segs.append((c, m))
    return segs


class Lockstep:
    """A group of followers with one layout, stepped together (see the module doc).

    Parameters
    ----------
    agents : sequence of Follower
        Same :class:`~agentd.state.StateLayout`.
    states : sequence of AgentState
        Their states at tick 0; each ``state.s`` becomes a row view of :attr:`S`.
    dt_ns : int
        The tick in scenario ns (``t_k = k * dt_ns * 1e-9``, the drivers' rule).
    n_ticks : int
        Ticks of the run.
    rows : int
        Publish ticks of the run (history rows).
    """

    def __init__(self, agents: Sequence[Follower], states: Sequence[AgentState], dt_ns: int,
                 n_ticks: int, rows: int) -> None:
        self.agents = list(agents)
        self.states = list(states)
        lay = self.lay = self.agents[0].layout
        g = self.g = len(self.agents)
        self.dt_ns = dt_ns
        self.dt = dt_ns * 1e-9
        self.n_ticks = n_ticks
        self.S = np.array([st.s for st in self.states], dtype=float).reshape(g, lay.size)
        for b, st in enumerate(self.states):
            st.s = self.S[b]
        self._S3 = self.S[:, :, None]
        self._SW3 = self.S[:, :lay.W_at, None]
        self.Ks = np.array([a._K for a in self.agents]).reshape(g, lay.p, lay.W_at)
        self.Ms = np.empty((g, lay.size, lay.size))
        self._segs = [mode_segments(a, dt_ns, n_ticks) for a in self.agents]
        self._mode = [_OFF] * g
        self._mask = [st.mask for st in self.states]
        self._seg_at = [0] * g
        for b in range(g):
            self._mode[b] = self._segs[b][0][1]
            self._set_M(b)
        self._split = [b for b in range(g) if self._mode[b] == _SPLIT]
        self._next = self._next_change()
        L = lay.L
        self.L = L
        self._max_age = [a.max_age for a in self.agents]
        self._ts = [list(st.sample_t_ns) for st in self.states]
        self._seg0 = [[0] * L for _ in range(g)]
        self._kst = [[self._first_stale(b, r, 0) for r in range(L)] for b in range(g)]
        self.TS = np.array(self._ts, dtype=np.int64).reshape(g, L)
        self.KST = np.array(self._kst, dtype=np.int64).reshape(g, L)
        self._uts = [st.u_t_ns for st in self.states]
        self.UTS = np.array(self._uts, dtype=np.int64)
        # publish-tick history
        self.XH = np.empty((rows, g, lay.W_at))
        self.UH = np.empty((rows, g, lay.p))
        self.UAH = np.empty((rows, g, lay.p))
        self.TSH = np.empty((rows, g, L), dtype=np.int64)
        self.UTSH = np.empty((rows, g), dtype=np.int64)
        self.STH = np.empty((rows, g, L), dtype=bool)
        self.row = 0

    # -- tick matrices and modes ---------------------------------------

    def _set_M(self, b: int) -> None:
        a = self.agents[b]
        self.Ms[b] = a._tick_matrix(self._mask[b], self._mode[b] == _ON)

    def _next_change(self) -> int:
        nxt = self.n_ticks
        for b in range(self.g):
            segs, i = self._segs[b], self._seg_at[b]
            if i + 1 < len(segs):
                nxt = min(nxt, segs[i + 1][0])
        return nxt

    def _remode(self, k: int) -> None:
        for b in range(self.g):
            segs = self._segs[b]
            i = self._seg_at[b]
            while i + 1 < len(segs) and segs[i + 1][0] <= k:
                i += 1
            if i != self._seg_at[b]:
                self._seg_at[b] = i
                self._mode[b] = segs[i][1]
                self._set_M(b)
        self._split = [b for b in range(self.g) if self._mode[b] == _SPLIT]
        self._next = self._next_change()

    # -- staleness --------------------------------------------------------

    def _first_stale(self, b: int, r: int, k0: int) -> int:
        """First tick ``k >= k0`` at which link ``r``'s held sample is older than its max_age.

        The step's test, ``(t - ts * 1e-9 if ts >= 0 else t) > max_age`` with ``t = k
        dt_ns 1e-9``, is monotone in ``k``: from an estimate, walk to its first tick."""
        a = self._max_age[b][r]
        if a == math.inf:
            return NEVER
        ts = self._ts[b][r]
        dt_ns = self.dt_ns
        c = ts * 1e-9 if ts >= 0 else 0.0
        k = int((a + c) / self.dt)
        if k < k0:
            k = k0
        if ts >= 0:
            if k * dt_ns * 1e-9 - c > a:
                while k > k0 and (k - 1) * dt_ns * 1e-9 - c > a:
                    k -= 1
                return k
            k += 1
            while not k * dt_ns * 1e-9 - c > a:
                k += 1
            return k
        if k * dt_ns * 1e-9 > a:
            while k > k0 and (k - 1) * dt_ns * 1e-9 > a:
                k -= 1
            return k
        k += 1
        while not k * dt_ns * 1e-9 > a:
            k += 1
        return k

    def merge(self, b: int, t: float, k: int, m) -> None:
        """One arrived message of agent ``b`` at tick ``k`` (time ``t``): ``Follower._merge``'s
        rule for it, then the staleness bookkeeping of the link it changed.

        The messages of a tick are merged in their order of arrival, as ``_merge`` does
        with the inbox."""
        a = self.agents[b]
        st = self.states[b]
        kind, src, t_ns = m.kind, m.src, m.t_ns
        if kind == "obs":
            r = a._link_index.get(src)
            if r is None:
                st.unexpected += 1
                return
            held_ns = st.sample_t_ns
            held = held_ns[r]
            if t_ns == held or (t_ns < held and src not in a._latest_obs):
                st.stale[a._stale_keys[src]] += 1
                return
            n0 = a.n0
            if len(m.x) != n0:
                st.unexpected += 1
                return
            if held < 0:
                st.aw[r] = a.weights[r]
                st.mask |= 1 << r
                self._mask[b] = st.mask
                self._set_M(b)
            held_ns[r] = t_ns
            i = self.lay.W_at + r * n0
            st.s[i:i + n0] = a._predict(t - t_ns * 1e-9).dot(m.x)
            # the link's new sample: settle the old one's stale ticks, find the new one's
            seg0, kst = self._seg0[b], self._kst[b]
            c0 = kst[r]
            if c0 < k:
                st.stale_ticks[r] += k - (c0 if c0 > seg0[r] else seg0[r])
            self._ts[b][r] = t_ns
            seg0[r] = k
            kst[r] = c = self._first_stale(b, r, k)
            self.TS[b, r] = t_ns
            self.KST[b, r] = c
        elif kind == "act" and src == a.id:
            u_ns = st.u_t_ns
            if t_ns == u_ns or (t_ns < u_ns and not a._latest_act):
                st.stale["act"] += 1
                return
            lay = self.lay
            if len(m.x) != lay.p:
                st.unexpected += 1
                return
            st.u_t_ns = t_ns
            st.s[lay.u_at:lay.z_at] = m.x
            self._uts[b] = t_ns
            self.UTS[b] = t_ns
        else:
            st.unexpected += 1

    # -- the tick -----------------------------------------------------------

    def publish(self, k: int) -> int:
        """A publish tick (after the merges, before :meth:`advance`): the command and
        the telemetry row.  Returns the row; ``xi`` of agent ``b`` is
        ``XH[row, b, xi_at:]`` and its command ``UH[row, b]``."""
        row = self.row
        lay = self.lay
        np.matmul(self.Ks, self._SW3, out=self.UH[row][:, :, None])
        self.XH[row] = self.S[:, :lay.W_at]
        self.UAH[row] = self.S[:, lay.u_at:lay.z_at]
        self.TSH[row] = self.TS
        self.UTSH[row] = self.UTS
        np.less_equal(self.KST, k, out=self.STH[row])
        self.row = row + 1
        return row

    def advance(self, k: int, t: float) -> None:
        """``s(t + dt) = M s(t)`` for every agent of the group (``Follower.step``'s advance)."""
        if k >= self._next:
            self._remode(k)
        if self._split:
            x1 = [(b, self.agents[b]._split_plant(t, self.states[b])) for b in self._split]
            self.S[...] = np.matmul(self.Ms, self._S3)[:, :, 0]
            n = self.lay.n
            for b, x in x1:
                self.S[b, :n] = x
        else:
            self.S[...] = np.matmul(self.Ms, self._S3)[:, :, 0]

    def finish(self, k_end: int, t_last: float | None) -> None:
        """End of the run at tick ``k_end``: settle the stale counts, set ``k`` and the
        last tick's command ``u`` of every state (``t_last``: the last tick's state was
        kept in :attr:`last_S`, or None when the run had no tick)."""
        for b, st in enumerate(self.states):
            seg0, kst = self._seg0[b], self._kst[b]
            for r in range(self.L):
                st.stale_ticks[r] += max(0, k_end - max(kst[r], seg0[r]))
                seg0[r] = k_end
            st.k = k_end
            if t_last is not None:
                st.u = self.agents[b]._K.dot(self.last_S[b, :self.lay.W_at])

    def keep_last(self) -> None:
        """Keep the state before the advance of the last tick (for the final ``u``)."""
        self.last_S = self.S.copy()

    # -- telemetry ------------------------------------------------------------

    def traces(self, t: np.ndarray, keep: np.ndarray) -> list[dict[str, np.ndarray]]:
        """Per agent, the telemetry series of the rows ``keep`` (times ``t``), in the
        names and order of the agent-by-agent driver."""
        lay = self.lay
        n, xi_at, W_at = lay.n, lay.xi_at, lay.W_at
        out = []
        m = int(keep.sum())
        for b, a in enumerate(self.agents):
            if m == 0:
                out.append({})
                continue
            XH = self.XH[keep, b]
            x = XH[:, :n].copy()
            ser = {"x": x, "y": np.matmul(a.C, x[:, :, None])[:, :, 0],
                   "xi": XH[:, xi_at:W_at].copy(), "u": self.UH[keep, b].copy(),
                   "u_applied": self.UAH[keep, b].copy()}
            ts = self.TSH[keep, b]
            st = self.STH[keep, b]
            uts = self.UTSH[keep, b]
            names: list[str] = []

            def row_names(i):
                keys = ["x", "y", "xi", "u", "u_applied"]
                for r, src in enumerate(a.in_links):
                    if ts[i, r] >= 0:
                        keys.append(a._age_keys[src])
                    keys.append(a._stale_flag_keys[r])
                if uts[i] >= 0:
                    keys.append("age_act")
                return keys

            for i in (0, m - 1):
                for key in row_names(i):
                    if key not in names:
                        names.append(key)
            for r, src in enumerate(a.in_links):
                col = ts[:, r]
                v = t - col * 1e-9
                v[col < 0] = np.nan
                ser[a._age_keys[src]] = v.reshape(m, 1)
                ser[a._stale_flag_keys[r]] = st[:, r].astype(float).reshape(m, 1)
            v = t - uts * 1e-9
            v[uts < 0] = np.nan
            ser["age_act"] = v.reshape(m, 1)
            out.append({key: ser[key] for key in names})
        return out
