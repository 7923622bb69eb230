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
   (``k % publish_every == 0``) the outbox holds ``obs`` (xi; the leader: its
   state), ``act`` (u) and ``tel`` (telemetry, see :meth:`Follower.step`).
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, NamedTuple, Protocol, Sequence

import numpy as np
from scipy.linalg import expm

from design.exceptions import GainsError
from mascore.errors import ConfigError

__all__ = [
    "Inbound", "Outbound", "AgentState", "Leader", "Follower", "build_agent",
    "plant_maps", "observer_maps",
]


# --------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class Inbound:
    """A received sample (what the model reads of a :class:`mascore.wire.Envelope`).

    Any object with these attributes is accepted by :meth:`Follower.step`,
    including :class:`mascore.wire.Envelope` itself.

    Attributes
    ----------
    kind : str
        ``"obs"`` (an in-neighbour's observer state; the leader's state) or
        ``"act"`` (the agent's own delayed actuation command).
    src : int
        Sender id (0 = leader).
    t_ns : int
        Send time, scenario nanoseconds.
    x : sequence of float
        The vector.
    """

    kind: str
    src: int
    t_ns: int
    x: Sequence[float]


class Outbound(NamedTuple):
    """A message to publish; the driver stamps sequence number and send time ``t``.

    Attributes
    ----------
    kind : str
        ``"obs"``, ``"act"`` or ``"tel"``.
    x : numpy.ndarray
        The vector (tel: the plant state).
    aux : dict of str to numpy.ndarray, optional
        Named vectors (telemetry only).
    """

    kind: str
    x: np.ndarray
    aux: Mapping[str, np.ndarray] | None = None


class _GainsLike(Protocol):
    def agent(self, i: int): ...


@dataclass(frozen=True)
class StateLayout:
    """Where each part of a follower's state sits in its state vector ``s``.

    ``s = [x (n), xi (n0), W (L*n0, row per in-link), u_applied (p), z (nz)]``
    where ``z`` is the disturbance exosystem's state (``sin``, ``cos`` of every
    term's phase).  The leader's vector is just ``x0``.
    """

    n: int
    n0: int = 0
    L: int = 0
    p: int = 0
    nz: int = 0

    @property
    def size(self) -> int:
        return self.n + self.n0 * (1 + self.L) + self.p + self.nz


class AgentState:
    """Mutable state of one agent at tick ``k`` (scenario time ``k dt``).

    Attributes
    ----------
    k : int
        Tick index of the state.
    s : numpy.ndarray
        The state vector (see :class:`StateLayout`); ``x``, ``xi``, ``W``,
        ``u_applied`` and ``z`` are views into it.
    x : numpy.ndarray
        Plant state (the leader: x0).
    xi : numpy.ndarray
        Observer state (followers; empty for the leader).
    W : numpy.ndarray
        Per in-link prediction ``e^{A0 (t - t_send)} xi_j(t_send)`` of the held
        sample at the state's time, one row per in-link (zero rows for links
        without a sample).
    u_applied : numpy.ndarray
        The input the plant is holding (the freshest arrived command; zero
        before the first).
    z : numpy.ndarray
        Disturbance exosystem state ``[sin(w_k t + phi_k), cos(w_k t + phi_k)]_k``.
    aw : numpy.ndarray
        Per in-link weight ``a_ij`` if the link has a sample, else 0.
    sample_t_ns : list of int
        Send time of the held sample per in-link (-1: none yet).
    u_t_ns : int
        Send time of the applied command (-1: none yet).
    u : numpy.ndarray
        The command computed at the last tick.
    stale : dict
        Count of samples ignored by the freshest-sample rule, per
        ``"obs_<src>"`` / ``"act"`` (older than or as old as the held one).
    unexpected : int
        Inbound messages that are not for this agent (wrong kind, sender or length).
    """

    __slots__ = ("k", "s", "layout", "aw", "mask", "sample_t_ns", "u_t_ns", "u", "stale",
                 "unexpected")

    def __init__(self, k: int, s: np.ndarray, layout: StateLayout, aw=None, mask: int = 0,
                 sample_t_ns=None, u_t_ns: int = -1, u=None, stale=None,
                 unexpected: int = 0) -> None:
        self.k = k
        self.s = s
        self.layout = layout
        self.aw = np.zeros(layout.L) if aw is None else aw
        self.mask = mask
        self.sample_t_ns = [-1] * layout.L if sample_t_ns is None else sample_t_ns
        self.u_t_ns = u_t_ns
        self.u = np.zeros(layout.p) if u is None else u
        self.stale = {} if stale is None else stale
        self.unexpected = unexpected

    # views into s
    @property
    def x(self) -> np.ndarray:
        return self.s[:self.layout.n]

    @x.setter
    def x(self, v) -> None:
        self.s[:self.layout.n] = v

    @property
    def xi(self) -> np.ndarray:
        lay = self.layout
        return self.s[lay.n:lay.n + lay.n0]

    @xi.setter
    def xi(self, v) -> None:
        lay = self.layout
        self.s[lay.n:lay.n + lay.n0] = v

    @property
    def W(self) -> np.ndarray:
        lay = self.layout
        a = lay.n + lay.n0
        return self.s[a:a + lay.L * lay.n0].reshape(lay.L, lay.n0)

    @property
    def u_applied(self) -> np.ndarray:
        lay = self.layout
        a = lay.n + lay.n0 * (1 + lay.L)
        return self.s[a:a + lay.p]

    @u_applied.setter
    def u_applied(self, v) -> None:
        lay = self.layout
        a = lay.n + lay.n0 * (1 + lay.L)
        self.s[a:a + lay.p] = v

    @property
    def z(self) -> np.ndarray:
        lay = self.layout
        return self.s[lay.size - lay.nz:]

    def copy(self) -> "AgentState":
        return AgentState(
            k=self.k, s=self.s.copy(), layout=self.layout, aw=self.aw.copy(), mask=self.mask,
            sample_t_ns=list(self.sample_t_ns), u_t_ns=self.u_t_ns, u=self.u.copy(),
            stale=dict(self.stale), unexpected=self.unexpected,
        )

    def __repr__(self) -> str:
        return f"AgentState(k={self.k}, x={self.x!r}, xi={self.xi!r})"


# --------------------------------------------------------------------------
# Exact discretisations (pure functions, also used by the tests)


@dataclass(frozen=True)
class PlantMaps:
    """``x(t+h) = Ad x(t) + Gu u + Gz z(t)`` over one interval of length ``h``.

    ``z(t) = [sin(w_k t + phi_k), cos(w_k t + phi_k)]_k`` is the disturbance
    exosystem's state; ``Gz`` is the map of the disturbance while it is on.
    """

    h: float
    Ad: np.ndarray
    Gu: np.ndarray
    Gz: np.ndarray


def _exo_matrices(vectors: np.ndarray, omegas: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """E (n x 2K) and W (2K x 2K) with ``v = E z``, ``z' = W z``."""
    K = len(omegas)
    E = np.zeros((n, 2 * K))
    Wm = np.zeros((2 * K, 2 * K))
    for k in range(K):
        E[:, 2 * k] = vectors[k]
        Wm[2 * k, 2 * k + 1] = omegas[k]
        Wm[2 * k + 1, 2 * k] = -omegas[k]
    return E, Wm


def plant_maps(A: np.ndarray, B: np.ndarray, h: float, vectors: np.ndarray | None = None,
               omegas: np.ndarray | None = None) -> PlantMaps:
    """Exact maps of ``x' = A x + B u + sum_k vectors[k] sin(w_k t + phi_k)`` over ``h``.

    Parameters
    ----------
    A, B : numpy.ndarray
        Plant matrices (n x n, n x p).
    h : float
        Interval length (scenario seconds), ``u`` held constant over it.
    vectors, omegas : numpy.ndarray, optional
        Disturbance terms (K x n, K); none means ``Gz`` is n x 0.

    Returns
    -------
    PlantMaps
        From the exponential of the augmented generator
        ``[[A, E, B], [0, W, 0], [0, 0, 0]]``.
    """
    n, p = B.shape
    if vectors is None or omegas is None or len(omegas) == 0:
        E, Wm = np.zeros((n, 0)), np.zeros((0, 0))
    else:
        E, Wm = _exo_matrices(np.asarray(vectors, float), np.asarray(omegas, float), n)
    K2 = E.shape[1]
    m = n + K2 + p
    M = np.zeros((m, m))
    M[:n, :n] = A
    M[:n, n:n + K2] = E
    M[:n, n + K2:] = B
    M[n:n + K2, n:n + K2] = Wm
    Phi = expm(M * h)
    return PlantMaps(h=h, Ad=Phi[:n, :n].copy(), Gu=Phi[:n, n + K2:].copy(),
                     Gz=Phi[:n, n:n + K2].copy())


@dataclass(frozen=True)
class ObserverMaps:
    """``xi(t+h) = F xi(t) + G S(t)`` for a fixed coupling ``c = eps sum a_ij``."""

    F: np.ndarray
    G: np.ndarray


def observer_maps(E0: np.ndarray, c: float, eps: float, h: float) -> ObserverMaps:
    """Exact observer maps over ``h`` given ``E0 = e^{A0 h}``.

    ``xi' = (A0 - c I) xi + eps S``, ``S' = A0 S``; since ``A0`` commutes with
    ``c I``: ``xi(t+h) = E0 (e^{-c h} xi + eps (1 - e^{-c h}) / c * S)``
    (``eps h S`` in the limit ``c -> 0``).
    """
    ech = math.exp(-c * h)
    g = eps * (-math.expm1(-c * h) / c if c > 0.0 else h)
    return ObserverMaps(F=E0 * ech, G=E0 * g)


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


def _expm_small(M: np.ndarray) -> np.ndarray:
    """``e^M`` by its Taylor series, for ``||M||_1 <= 1`` (no LAPACK call)."""
    n = M.shape[0]
    out = np.eye(n)
    term = np.eye(n)
    for j in range(1, 30):
        term = term.dot(M) / j
        out += term
        if np.abs(term).max() < 1e-18:
            break
    return out


class _Prediction:
    """``e^{A0 age}``: powers of ``e^{A0 dt}`` for ages on the tick grid, a short
    Taylor series for the off-grid remainder.

    The real-time path never calls a LAPACK routine here (scipy's ``expm`` can
    stall for milliseconds when BLAS threads compete for the cores); the table
    grows by one 2-matrix product per new tick of age, so a 60 s age at 200 Hz
    costs 12 000 small products once.
    """

    def __init__(self, A0: np.ndarray, dt: float) -> None:
        self.A0 = A0
        self.dt = dt
        n = A0.shape[0]
        self._E = expm(A0 * dt)
        self._Einv = expm(-A0 * dt)
        self._pos = [np.eye(n)]       # e^{A0 m dt}, m = 0, 1, ...
        self._neg = [np.eye(n)]       # e^{-A0 m dt}
        self._small = float(np.abs(A0).sum(axis=0).max()) * dt <= 1.0
        self.off_grid = 0

    def power(self, m: int) -> np.ndarray:
        table, E = (self._pos, self._E) if m >= 0 else (self._neg, self._Einv)
        m = abs(m)
        while len(table) <= m:
            table.append(table[-1].dot(E))
        return table[m]

    def __call__(self, age: float) -> np.ndarray:
        dt = self.dt
        m = round(age / dt)
        r = age - m * dt
        if abs(r) <= 2e-9 + 1e-12 * abs(age):
            return self.power(m)
        self.off_grid += 1
        if self._small:
            return self.power(m).dot(_expm_small(self.A0 * r))
        return expm(self.A0 * age)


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
    """

    kind = "leader"

    def __init__(self, A0: np.ndarray, C0: np.ndarray, x0: np.ndarray, dt: float,
                 publish_every: int = 1) -> None:
        self.id = 0
        self.dt = _check_dt(dt)
        self.A0 = np.asarray(A0, float)
        self.C0 = np.asarray(C0, float)
        self.x0 = np.asarray(x0, float)
        self.n = self.A0.shape[0]
        self.q = self.C0.shape[0]
        self.publish_every = _check_every(publish_every)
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
        if state.k % self.publish_every == 0:
            x = state.s.copy()
            out.append(Outbound("obs", x))
            out.append(Outbound("tel", x, {"x": x, "y": self.C0.dot(x)}))
        state.s = self.E0.dot(state.s)
        state.k += 1
        return state, out


def _check_every(every) -> int:
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ConfigError(f"publish_every: must be a positive integer, got {every!r}")
    return int(every)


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
    """

    kind = "follower"

    def __init__(self, agent_id: int, A: np.ndarray, B: np.ndarray, C: np.ndarray,
                 x0: np.ndarray, A0: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                 in_links: Sequence[tuple[int, float]], epsilon: float, dt: float,
                 disturbance=None, publish_every: int = 1) -> None:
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
        self.in_links = tuple(int(s) for s, _ in in_links)
        self.weights = np.array([float(w) for _, w in in_links])
        self._link_index = {s: r for r, s in enumerate(self.in_links)}
        self.dims = {("obs", s): self.n0 for s in self.in_links}
        self.dims[("act", self.id)] = self.p
        self._stale_keys = {s: f"obs_{s}" for s in self.in_links}
        self._age_keys = {s: f"age_{s}" for s in self.in_links}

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
        self._ox = 0
        self._oxi = lay.n
        self._oW = lay.n + lay.n0
        self._ou = self._oW + L * lay.n0
        self._oz = self._ou + lay.p
        self._nk = lay.n + lay.n0                      # the law reads s[:n + n0]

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
        self._predict = _Prediction(self.A0, dt)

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
        ox, oxi, oW, ou, oz = self._ox, self._oxi, self._oW, self._ou, self._oz
        M[ox:ox + n, ox:ox + n] = pm.Ad
        M[ox:ox + n, ou:ou + p] = pm.Gu
        if dist_on:
            M[ox:ox + n, oz:oz + lay.nz] = pm.Gz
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
        s = np.zeros(self.layout.size)
        s[:self.n] = self.x0
        s[self._oz:self._oz + self.layout.nz:2] = np.sin(self._dphi)
        s[self._oz + 1:self._oz + self.layout.nz:2] = np.cos(self._dphi)
        return AgentState(
            k=0, s=s, layout=self.layout,
            stale={**{k: 0 for k in self._stale_keys.values()}, "act": 0},
        )

    def output(self, state: AgentState) -> np.ndarray:
        return self.C @ state.x

    def control(self, x: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """``u = K1 x + K2 xi``."""
        return self.K1 @ x + self.K2 @ xi

    def ages(self, state: AgentState) -> dict[int, float]:
        """Measured age (scenario s) of the held sample per in-link, at the state's time."""
        t = state.k * self.dt
        return {s: t - state.sample_t_ns[r] * 1e-9
                for r, s in enumerate(self.in_links) if state.sample_t_ns[r] >= 0}

    def disturbance_value(self, t: float) -> np.ndarray:
        if self._dv is None or not (self._d_on <= t < self._d_off):
            return np.zeros(self.n)
        return self._dv.T @ np.sin(self._dw * t + self._dphi)

    # -- the tick ---------------------------------------------------------

    def _merge(self, t: float, state: AgentState, inbox: Iterable) -> None:
        idx = self._link_index
        s = state.s
        n0 = self.n0
        for m in inbox:
            kind, src, t_ns = m.kind, m.src, m.t_ns
            if kind == "obs":
                r = idx.get(src)
                if r is None:
                    state.unexpected += 1
                    continue
                if t_ns <= state.sample_t_ns[r]:
                    state.stale[self._stale_keys[src]] += 1
                    continue
                if len(m.x) != n0:
                    state.unexpected += 1
                    continue
                if state.sample_t_ns[r] < 0:
                    state.aw[r] = self.weights[r]
                    state.mask |= 1 << r
                state.sample_t_ns[r] = t_ns
                b = self._oW + r * n0
                s[b:b + n0] = self._predict(t - t_ns * 1e-9).dot(m.x)
            elif kind == "act" and src == self.id:
                if t_ns <= state.u_t_ns:
                    state.stale["act"] += 1
                    continue
                if len(m.x) != self.p:
                    state.unexpected += 1
                    continue
                state.u_t_ns = t_ns
                s[self._ou:self._ou + self.p] = m.x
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
            ``age_act`` once a command has arrived (1-vectors, scenario s).
        """
        _check_time(t, state, self.dt)
        if inbox:
            self._merge(t, state, inbox)
        s = state.s
        u = self._K.dot(s[:self._nk])
        state.u = u
        out: list[Outbound] = []
        if state.k % self.publish_every == 0:
            x_c = s[:self.n].copy()
            xi_c = s[self._oxi:self._oW].copy()
            out.append(Outbound("obs", xi_c))
            out.append(Outbound("act", u))
            aux = {"x": x_c, "y": self.C.dot(x_c), "xi": xi_c, "u": u,
                   "u_applied": s[self._ou:self._oz].copy()}
            for r, src in enumerate(self.in_links):
                ts = state.sample_t_ns[r]
                if ts >= 0:
                    aux[self._age_keys[src]] = np.array([t - ts * 1e-9])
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
    scenario : design.scenario.Scenario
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
        return Leader(L.A, L.C, L.x0, dt, every)
    if agent_id not in scenario.ids:
        ids = ", ".join(str(i) for i in (0, *scenario.ids))
        raise ConfigError(
            f"agent: {agent_id} is not in scenario {scenario.name!r} (agents {ids})")
    f = scenario.follower(agent_id)
    g = _agent_gains(gains, agent_id)
    return Follower(
        agent_id, f.A, f.B, f.C, f.x0, L.A, g.K1, g.K2, scenario.in_neighbors(agent_id),
        scenario.observer.epsilon, dt, f.disturbance, every,
    )
