"""The agent model: one deterministic tick of a leader or a follower (pure).

No clock, no I/O: a driver (the real-time daemon, :mod:`agentd.daemon`, or the
offline simulation, :mod:`agentd.simulate`) calls ::

    agent = build_agent(scenario, agent_id, gains, dt)
    state = agent.initial_state()
    state, outbox = agent.step(t, state, inbox)      # t = state.k * dt

at scenario times ``t = k dt`` and publishes ``outbox``.  The same code runs in
both drivers, so a live run and an offline run differ only in clock and
transport.

Follower i (paper eqs. ``mas_heterogeneous``, ``leader_observer_heterogeneous``
and ``input_heterogeneous`` with the corrected sign, see ``docs/agentd.md``)::

    x'  = A x + B u_applied + v(t)
    xi' = A0 xi + eps * sum_{j with a sample} a_ij (e^{A0 age_j} xi_j(t - age_j) - xi)
    u   = K1 x + K2 xi,          K2 = U - K1 X

Leader (agent 0): ``x0' = A0 x0``.  The homogeneous variant is the same code
with ``A0 = A``, ``X = I``, ``U = 0`` (``K1 = K``, ``K2 = -K``).

Time semantics of one tick ``step(t, state, inbox)``:

1. The inbox (messages that arrived since the previous tick) is merged: per
   in-link the *freshest* sample is kept (largest send time; a late,
   overtaken packet never replaces a newer one, an equal send time is a
   duplicate).  The actuation input is the freshest arrived ``act`` command of
   the agent itself (zero before the first).
2. Each held sample is predicted to ``t`` with ``e^{A0 age}``, ``age = t -
   t_send`` (the measured delay, Assumption 2 of the paper).  Links with no
   sample yet are left out of the observer: their ``a_ij`` is dropped from
   the sum and from the ``-xi`` term.
3. The command ``u(t) = K1 x(t) + K2 xi(t)`` is computed; on publish ticks
   (``k % publish_every == publish_phase``: 0, or the agent's id modulo
   ``publish_every`` when ``runtime.publication = "staggered"``) the outbox
   holds ``obs`` (xi; the leader: its state), ``act`` (u) and ``tel``
   (telemetry, see :meth:`Follower.step`).
4. The state is advanced *exactly* over ``[t, t + dt]``: the plant with the
   held input and the sinusoidal disturbance as an exosystem inside one matrix
   exponential (a tick containing the disturbance's switch-on or switch-off
   time is split there, so results do not depend on the tick rate); the
   observer with the held predictions, which obey ``w' = A0 w`` between
   samples, so that ``xi(t+dt) = e^{A0 dt} (e^{-c dt} xi + eps (1 - e^{-c
   dt})/c S)`` with ``c = eps sum a_ij`` over the links with a sample and
   ``S = sum a_ij w_j(t)``.

``step`` updates ``state`` in place (no per-tick allocation of state) and
returns it; use :meth:`AgentState.copy` to keep a snapshot.  Outbound vectors
are fresh arrays, safe to keep.

The records (:class:`~agentd.state.Outbound`, :class:`~agentd.state.StateLayout`,
:class:`~agentd.state.AgentState`) live in :mod:`agentd.state`, the exact
discretisations in :mod:`agentd.discretise`; this module holds the agents'
tick and their construction from a scenario.  A received message is a
:class:`mascore.wire.Envelope` (the model reads its ``kind``, ``src``,
``t_ns`` and ``x``).  It is about 500 lines because the follower's tick is
one piece (merge, law, publication and the one-product advance share the
state layout and the cached tick matrices); splitting it would spread one
step function over several files.
"""

from __future__ import annotations

import math
from typing import Iterable, Protocol, Sequence

import numpy as np
from scipy.linalg import expm

from agentd.discretise import ObserverMaps, PlantMaps, Prediction, observer_maps, plant_maps
from agentd.state import AgentState, Outbound, StateLayout
from design.exceptions import GainsError
from mascore.errors import ConfigError

__all__ = [
    "Outbound", "AgentState", "StateLayout", "Leader", "Follower", "build_agent",
    "plant_maps", "observer_maps", "default_publish_every", "publish_phase",
]


class _GainsLike(Protocol):
    def agent(self, i: int): ...


# --------------------------------------------------------------------------
# Agents


def _as2d(a, name: str, rows: int, cols: int, who: str) -> np.ndarray:
    try:
        m = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise GainsError(f"gains agent {who}: {name} is not a numeric matrix") from None
    if m.ndim == 1 and rows == 1:
        m = m.reshape(1, -1)
    if m.shape != (rows, cols):
        raise GainsError(
            f"gains agent {who}: {name} is {'x'.join(map(str, m.shape))}, expected {rows}x{cols}")
    if not np.all(np.isfinite(m)):
        raise GainsError(f"gains agent {who}: {name} holds NaN or infinity")
    return m


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt: must be a positive number of scenario seconds, got {dt!r}")
    return dt


def _check_time(t: float, state: AgentState, dt: float) -> None:
    want = state.k * dt
    if abs(t - want) > 1e-6 * dt + 1e-9:
        raise ValueError(
            f"step at t={t!r} but the state is at tick {state.k} (t={want!r}); "
            "ticks must be consecutive")



class Leader:
    """Agent 0: ``x0' = A0 x0``, publishing its state as ``obs``.

    Attributes
    ----------
    id : int
        Always 0.
    n : int
        State dimension.
    dims : dict
        ``{(kind, src): length}`` of the messages it accepts (none).
    in_links : tuple
        Empty.
    publish_every : int
        Ticks between publications.
    publish_phase : int
        It publishes on the ticks ``k % publish_every == publish_phase``.
    """

    kind = "leader"

    def __init__(self, A0: np.ndarray, C0: np.ndarray, x0: np.ndarray, dt: float,
                 publish_every: int = 1, publish_phase: int = 0) -> None:
        self.id = 0
        self.dt = _check_dt(dt)
        self.A0 = np.asarray(A0, float)
        self.C0 = np.asarray(C0, float)
        self.x0 = np.asarray(x0, float)
        self.n = self.A0.shape[0]
        self.q = self.C0.shape[0]
        self.publish_every = _check_every(publish_every)
        self.publish_phase = _check_phase(publish_phase, self.publish_every)
        self.in_links: tuple[int, ...] = ()
        self.dims: dict[tuple[str, int], int] = {}
        self.layout = StateLayout(n=self.n)
        self.E0 = expm(self.A0 * self.dt)

    def initial_state(self) -> AgentState:
        return AgentState(k=0, s=self.x0.copy(), layout=self.layout)

    def output(self, state: AgentState) -> np.ndarray:
        return self.C0 @ state.x

    def step(self, t: float, state: AgentState, inbox: Iterable = ()) -> tuple[AgentState, list[Outbound]]:
        """One tick: publish (on publish ticks) ``obs`` = x0 and ``tel`` {x, y}; advance.

        The leader receives nothing; anything in ``inbox`` is counted as
        ``unexpected``.
        """
        _check_time(t, state, self.dt)
        for _ in inbox:
            state.unexpected += 1
        out: list[Outbound] = []
        if state.k % self.publish_every == self.publish_phase:
            x = state.s.copy()
            out.append(Outbound("obs", x))
            out.append(Outbound("tel", x, {"x": x, "y": self.C0.dot(x)}))
        state.s = self.E0.dot(state.s)
        state.k += 1
        return state, out


def _flag(v: float) -> np.ndarray:
    a = np.array([v])
    a.flags.writeable = False          # shared by every telemetry row: read-only
    return a


#: The ``stale_<src>`` telemetry vectors, 0.0 and 1.0.
_FLAG = (_flag(0.0), _flag(1.0))


def _check_every(every) -> int:
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ConfigError(f"publish_every: must be a positive integer, got {every!r}")
    return int(every)


def _check_phase(phase, every: int) -> int:
    if (isinstance(phase, bool) or not isinstance(phase, (int, np.integer))
            or not 0 <= phase < every):
        raise ConfigError(f"publish_phase: must be an integer in [0, {every}), got {phase!r}")
    return int(phase)


def publish_phase(scenario, agent_id: int, every: int) -> int:
    """The tick phase agent ``agent_id`` publishes on: 0 for every agent when
    ``runtime.publication`` is ``aligned``, ``agent_id % every`` when ``staggered``."""
    if getattr(scenario.runtime, "publication", "aligned") == "staggered":
        return int(agent_id) % every
    return 0


class Follower:
    """Follower i: plant, distributed observer and control law (see the module doc).

    The whole state advances over one tick by one matrix-vector product
    ``s(t + dt) = M s(t)`` (see :class:`StateLayout`), with ``M`` built once per
    set of links holding a sample and disturbance on/off, and cached.

    Attributes
    ----------
    id : int
        Agent id.
    n, p, q : int
        Plant state, input and output dimensions.
    n0 : int
        Leader (observer) state dimension.
    in_links : tuple of int
        Sources of the ``obs`` in-links, in the scenario's order.
    weights : numpy.ndarray
        ``a_ij`` per in-link.
    dims : dict
        ``{("obs", j): n0 for j in in_links} | {("act", id): p}``: the lengths
        of the messages it accepts (for :func:`mascore.wire.decode`).
    publish_every : int
        Ticks between publications of obs, act and tel.
    publish_phase : int
        It publishes on the ticks ``k % publish_every == publish_phase``.
    latest_delivered : frozenset
        In-link sources (``"act"`` for the own actuation link) with the paper's
        delay semantics: the sample held is the latest *delivered*, also when it
        is older than the one held (``t - tau(t)`` running backwards); on the
        other links it is the freshest by send time.
    max_age : tuple of float
        Per in-link, the age (scenario s) past which the held sample is
        *stale*: flagged ``stale_<src>`` in telemetry and counted in
        ``state.stale_ticks`` (a link without a sample is stale once ``t``
        exceeds it).  The sample is still used: the prediction ``e^{A0 age}``
        is exact for the leader's own motion (``docs/faults-checkpoint.md``).
    """

    kind = "follower"

    def __init__(self, agent_id: int, A: np.ndarray, B: np.ndarray, C: np.ndarray,
                 x0: np.ndarray, A0: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                 in_links: Sequence[tuple[int, float]], epsilon: float, dt: float,
                 disturbance=None, publish_every: int = 1,
                 latest_delivered: Iterable[str | int] = (),
                 max_age: Sequence[float] | None = None, publish_phase: int = 0) -> None:
        self.id = int(agent_id)
        self.dt = dt = _check_dt(dt)
        self.A = np.asarray(A, float)
        self.B = np.asarray(B, float)
        self.C = np.asarray(C, float)
        self.x0 = np.asarray(x0, float)
        self.A0 = np.asarray(A0, float)
        self.n, self.p = self.B.shape
        self.q = self.C.shape[0]
        self.n0 = self.A0.shape[0]
        self.K1 = _as2d(K1, "K1", self.p, self.n, str(self.id))
        self.K2 = _as2d(K2, "K2", self.p, self.n0, str(self.id))
        self._K = np.hstack([self.K1, self.K2])
        self.eps = float(epsilon)
        if not (math.isfinite(self.eps) and self.eps >= 0):
            raise ConfigError(f"observer.epsilon: must be >= 0, got {epsilon!r}")
        self.publish_every = _check_every(publish_every)
        self.publish_phase = _check_phase(publish_phase, self.publish_every)
        self.in_links = tuple(int(s) for s, _ in in_links)
        self.weights = np.array([float(w) for _, w in in_links])
        self._link_index = {s: r for r, s in enumerate(self.in_links)}
        self.dims = {("obs", s): self.n0 for s in self.in_links}
        self.dims[("act", self.id)] = self.p
        self._stale_keys = {s: f"obs_{s}" for s in self.in_links}
        self._age_keys = {s: f"age_{s}" for s in self.in_links}
        self._stale_flag_keys = tuple(f"stale_{s}" for s in self.in_links)
        ma = [math.inf] * len(self.in_links) if max_age is None else [float(a) for a in max_age]
        if len(ma) != len(self.in_links) or not all(a > 0 for a in ma):
            raise ConfigError(f"max_age: expected {len(self.in_links)} positive ages (one per "
                              f"in-link), got {list(ma)!r}")
        self.max_age = tuple(ma)
        self.latest_delivered = frozenset(latest_delivered)
        self._latest_obs = frozenset(s for s in self.in_links if s in self.latest_delivered)
        self._latest_act = "act" in self.latest_delivered

        self.disturbance = disturbance
        if disturbance is not None and len(disturbance.omegas) > 0:
            self._dv = np.asarray(disturbance.vectors, float)
            self._dw = np.asarray(disturbance.omegas, float)
            self._dphi = np.asarray(disturbance.phases, float)
            self._d_on, self._d_off = float(disturbance.start), float(disturbance.stop)
        else:
            self._dv = None
            self._dw = np.zeros(0)
            self._dphi = np.zeros(0)
            self._d_on, self._d_off = math.inf, math.inf
        L = len(self.in_links)
        self.layout = lay = StateLayout(self.n, self.n0, L, self.p, 2 * len(self._dw))

        self._maps_cache: dict[float, PlantMaps] = {}
        self._pm = self._plant_maps(dt)
        for sw in (self._d_on, self._d_off):          # the split ticks, ahead of time
            if math.isfinite(sw):
                a = math.floor(sw / dt) * dt
                if 1e-9 * dt < sw - a < dt * (1 - 1e-9):
                    self._plant_maps(sw - a)
                    self._plant_maps(a + dt - sw)
        self.E0 = expm(self.A0 * dt)
        self._obs_maps: dict[float, ObserverMaps] = {}
        self._M: dict[tuple[int, bool], np.ndarray] = {}
        self._predict = Prediction(self.A0, dt)

    # -- set-up helpers ---------------------------------------------------

    def _plant_maps(self, h: float) -> PlantMaps:
        key = round(h, 12)
        pm = self._maps_cache.get(key)
        if pm is None:
            pm = plant_maps(self.A, self.B, h, self._dv, self._dw)
            if len(self._maps_cache) < 64:
                self._maps_cache[key] = pm
        return pm

    def _omaps(self, c: float) -> ObserverMaps:
        om = self._obs_maps.get(c)
        if om is None:
            om = observer_maps(self.E0, c, self.eps, self.dt)
            self._obs_maps[c] = om
        return om

    def _tick_matrix(self, mask: int, dist_on: bool) -> np.ndarray:
        """``M`` of ``s(t + dt) = M s(t)`` for the links in ``mask`` (bit r = link r)."""
        key = (mask, dist_on)
        M = self._M.get(key)
        if M is not None:
            return M
        lay, pm = self.layout, self._pm
        n, n0, L, p = lay.n, lay.n0, lay.L, lay.p
        aw = np.array([self.weights[r] if mask >> r & 1 else 0.0 for r in range(L)])
        om = self._omaps(self.eps * float(aw.sum()))
        M = np.zeros((lay.size, lay.size))
        oxi, oW, ou, oz = lay.xi_at, lay.W_at, lay.u_at, lay.z_at
        M[:n, :n] = pm.Ad
        M[:n, ou:ou + p] = pm.Gu
        if dist_on:
            M[:n, oz:oz + lay.nz] = pm.Gz
        M[oxi:oxi + n0, oxi:oxi + n0] = om.F
        for r in range(L):
            b = oW + r * n0
            M[oxi:oxi + n0, b:b + n0] = om.G * aw[r]
            M[b:b + n0, b:b + n0] = self.E0
        M[ou:ou + p, ou:ou + p] = np.eye(p)
        for k, w in enumerate(self._dw):                # z = [sin, cos] rotated by w dt
            c, s_ = math.cos(w * self.dt), math.sin(w * self.dt)
            b = oz + 2 * k
            M[b:b + 2, b:b + 2] = [[c, s_], [-s_, c]]
        self._M[key] = M
        return M

    def initial_state(self) -> AgentState:
        """Tick 0: ``x = x0``, ``xi = 0``, no samples, zero input (the paper's set-up)."""
        lay = self.layout
        s = np.zeros(lay.size)
        s[:self.n] = self.x0
        s[lay.z_at:lay.size:2] = np.sin(self._dphi)
        s[lay.z_at + 1:lay.size:2] = np.cos(self._dphi)
        return AgentState(
            k=0, s=s, layout=self.layout,
            stale={**{k: 0 for k in self._stale_keys.values()}, "act": 0},
        )

    def output(self, state: AgentState) -> np.ndarray:
        return self.C @ state.x

    @property
    def off_grid_predictions(self) -> int:
        """How many received samples had a send time off the tick grid (their
        prediction ``e^{A0 age}`` needed a series for the remainder)."""
        return self._predict.off_grid

    def ages(self, state: AgentState) -> dict[int, float]:
        """Measured age (scenario s) of the held sample per in-link, at the state's time."""
        t = state.k * self.dt
        return {s: t - state.sample_t_ns[r] * 1e-9
                for r, s in enumerate(self.in_links) if state.sample_t_ns[r] >= 0}

    # -- the tick ---------------------------------------------------------

    def _merge(self, t: float, state: AgentState, inbox: Iterable) -> None:
        idx = self._link_index
        s = state.s
        n0 = self.n0
        lay = self.layout
        held_ns = state.sample_t_ns
        predict = self._predict
        for m in inbox:
            kind, src, t_ns = m.kind, m.src, m.t_ns
            if kind == "obs":
                r = idx.get(src)
                if r is None:
                    state.unexpected += 1
                    continue
                held = held_ns[r]
                if t_ns == held or (t_ns < held and src not in self._latest_obs):
                    state.stale[self._stale_keys[src]] += 1
                    continue
                if len(m.x) != n0:
                    state.unexpected += 1
                    continue
                if held < 0:
                    state.aw[r] = self.weights[r]
                    state.mask |= 1 << r
                held_ns[r] = t_ns
                b = lay.W_at + r * n0
                s[b:b + n0] = predict(t - t_ns * 1e-9).dot(m.x)
            elif kind == "act" and src == self.id:
                if t_ns == state.u_t_ns or (t_ns < state.u_t_ns and not self._latest_act):
                    state.stale["act"] += 1
                    continue
                if len(m.x) != self.p:
                    state.unexpected += 1
                    continue
                state.u_t_ns = t_ns
                s[lay.u_at:lay.z_at] = m.x
            else:
                state.unexpected += 1

    def _split_plant(self, t: float, state: AgentState) -> np.ndarray:
        """x(t + dt) over a tick that contains a disturbance switch time, split there."""
        t1 = t + self.dt
        on, off = self._d_on, self._d_off
        tol = 1e-9 * self.dt
        cuts = sorted({t, t1, *(s for s in (on, off) if t + tol < s < t1 - tol)})
        x = state.x.copy()
        u = state.u_applied
        nz = self.layout.nz
        for a, b in zip(cuts[:-1], cuts[1:]):
            pm = self._plant_maps(b - a)
            x = pm.Ad @ x + pm.Gu @ u
            if on <= 0.5 * (a + b) < off:
                arg = self._dw * a + self._dphi
                z = np.empty(nz)
                z[0::2] = np.sin(arg)
                z[1::2] = np.cos(arg)
                x = x + pm.Gz @ z
        return x

    def step(self, t: float, state: AgentState, inbox: Iterable = ()) -> tuple[AgentState, list[Outbound]]:
        """One tick at scenario time ``t`` (= ``state.k * dt``).

        Returns
        -------
        state : AgentState
            The same object, advanced to ``t + dt``.
        outbox : list of Outbound
            On publish ticks: ``obs`` (xi), ``act`` (u) and ``tel`` with ``x``
            = the plant state and aux ``x, y, xi, u`` (computed command),
            ``u_applied``, ``age_<src>`` per in-link with a sample and
            ``age_act`` once a command has arrived (1-vectors, scenario s),
            ``stale_<src>`` per in-link (1-vector, 1.0 when the held sample
            is older than the link's ``max_age``, else 0.0).
        """
        _check_time(t, state, self.dt)
        if inbox:
            self._merge(t, state, inbox)
        s = state.s
        lay = self.layout
        u = self._K.dot(s[:lay.W_at])            # [K1 K2] [x; xi]
        state.u = u
        stale = 0                                # bit r: in-link r is stale
        r = 0
        for ts, a in zip(state.sample_t_ns, self.max_age):
            if (t - ts * 1e-9 if ts >= 0 else t) > a:
                state.stale_ticks[r] += 1
                stale |= 1 << r
            r += 1
        out: list[Outbound] = []
        if state.k % self.publish_every == self.publish_phase:
            x_c = s[:self.n].copy()
            xi_c = s[lay.xi_at:lay.W_at].copy()
            out.append(Outbound("obs", xi_c))
            out.append(Outbound("act", u))
            aux = {"x": x_c, "y": self.C.dot(x_c), "xi": xi_c, "u": u,
                   "u_applied": s[lay.u_at:lay.z_at].copy()}
            for r, src in enumerate(self.in_links):
                ts = state.sample_t_ns[r]
                if ts >= 0:
                    aux[self._age_keys[src]] = np.array([t - ts * 1e-9])
                aux[self._stale_flag_keys[r]] = _FLAG[stale >> r & 1]
            if state.u_t_ns >= 0:
                aux["age_act"] = np.array([t - state.u_t_ns * 1e-9])
            out.append(Outbound("tel", x_c, aux))
        # Advance: one product for plant, observer, predictions, input and exosystem.
        t1 = t + self.dt
        on, off = self._d_on, self._d_off
        tol = 1e-9 * self.dt
        if t1 <= on + tol or t >= off - tol:
            state.s = self._tick_matrix(state.mask, False).dot(s)
        elif t >= on - tol and t1 <= off + tol:
            state.s = self._tick_matrix(state.mask, True).dot(s)
        else:
            x1 = self._split_plant(t, state)
            state.s = self._tick_matrix(state.mask, False) @ s
            state.s[:self.n] = x1
        state.k += 1
        return state, out


# --------------------------------------------------------------------------
# Construction from a scenario and a gains record


def _agent_gains(gains, i: int):
    if gains is None:
        raise GainsError(f"gains: follower {i} needs gains (K1, K2), none given")
    try:
        return gains.agent(i)
    except (KeyError, IndexError, LookupError):
        raise GainsError(f"gains: no entry for agent {i}") from None


def default_publish_every(scenario) -> int:
    """``round(tick_hz / publish_hz)`` from the scenario's runtime section (>= 1)."""
    from netem.wiring import publish_every

    rt = scenario.runtime
    return publish_every(rt.tick_hz, rt.publish_hz)


def build_agent(scenario, agent_id: int, gains: _GainsLike | None, dt: float,
                publish_every: int | None = None) -> Leader | Follower:
    """The model of agent ``agent_id`` (0 = leader) of ``scenario``.

    Parameters
    ----------
    scenario : scenario.Scenario
        The run's scenario.
    agent_id : int
        0 for the leader, else a follower id.
    gains : design.gains.Gains or None
        ``gains.agent(i)`` gives ``K1`` (p x n) and ``K2`` (p x n0); ignored for
        the leader.
    dt : float
        Scenario seconds per tick (``time_scale / tick_hz``).
    publish_every : int, optional
        Ticks between publications (default ``round(tick_hz / publish_hz)``).

    Raises
    ------
    mascore.errors.ConfigError
        ``agent_id`` not in the scenario, or bad ``dt``.
    design.exceptions.GainsError
        Missing gains or gains of the wrong dimensions (one line naming the matrix).
    """
    every = default_publish_every(scenario) if publish_every is None else publish_every
    if isinstance(agent_id, bool) or not isinstance(agent_id, (int, np.integer)):
        raise ConfigError(f"agent: expected an integer id, got {agent_id!r}")
    agent_id = int(agent_id)
    L = scenario.leader
    if agent_id == 0:
        return Leader(L.A, L.C, L.x0, dt, every, publish_phase(scenario, 0, every))
    if agent_id not in scenario.ids:
        ids = ", ".join(str(i) for i in (0, *scenario.ids))
        raise ConfigError(
            f"agent: {agent_id} is not in scenario {scenario.name!r} (agents {ids})")
    f = scenario.follower(agent_id)
    g = _agent_gains(gains, agent_id)
    paper = [("act" if lk.kind == "act" else lk.src) for lk in scenario.links
             if lk.dst == agent_id and getattr(lk, "semantics", "network") == "paper"]
    from agentd.recovery import max_ages

    return Follower(
        agent_id, f.A, f.B, f.C, f.x0, L.A, g.K1, g.K2, scenario.in_neighbors(agent_id),
        scenario.observer.epsilon, dt, f.disturbance, every, latest_delivered=paper,
        max_age=max_ages(scenario, agent_id),
        publish_phase=publish_phase(scenario, agent_id, every),
    )
