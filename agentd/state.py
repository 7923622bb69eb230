"""The agent model's records: what a tick publishes and the state it advances.

:class:`StateLayout` says where each part of a follower's state sits in its
state vector; :class:`AgentState` holds that vector (and the bookkeeping of
held samples) and gives named views into it; :class:`Outbound` is a message
to publish.  The received message is :class:`mascore.wire.Envelope`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, NamedTuple

import numpy as np

__all__ = ["Outbound", "StateLayout", "AgentState"]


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


@dataclass(frozen=True)
class StateLayout:
    """Where each part of a follower's state sits in its state vector ``s``.

    ``s = [x (n), xi (n0), W (L*n0, row per in-link), u_applied (p), z (nz)]``
    where ``z`` is the disturbance exosystem's state (``sin``, ``cos`` of every
    term's phase).  The leader's vector is just ``x0``.

    Attributes
    ----------
    n, n0, L, p, nz : int
        Plant state, observer (leader) state, in-link count, input and
        exosystem dimensions.
    xi_at, W_at, u_at, z_at : int
        Derived: index in ``s`` where ``xi``, ``W``, ``u_applied`` and ``z``
        start (``x`` starts at 0); ``xi_at`` is also where ``x`` ends, so the
        control law's operand ``[x, xi]`` is ``s[:W_at]``.
    size : int
        Derived: length of ``s``.
    """

    n: int
    n0: int = 0
    L: int = 0
    p: int = 0
    nz: int = 0
    xi_at: int = field(init=False, repr=False, compare=False)
    W_at: int = field(init=False, repr=False, compare=False)
    u_at: int = field(init=False, repr=False, compare=False)
    z_at: int = field(init=False, repr=False, compare=False)
    size: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Plain attributes, not properties: the tick reads them on every call.
        at = object.__setattr__
        at(self, "xi_at", self.n)
        at(self, "W_at", self.n + self.n0)
        at(self, "u_at", self.n + self.n0 * (1 + self.L))
        at(self, "z_at", self.u_at + self.p)
        at(self, "size", self.z_at + self.nz)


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
        Received messages that are not for this agent (wrong kind, sender or length).
    stale_ticks : list of int
        Per in-link, the ticks at which the held sample was older than the
        link's ``max_age`` (no sample yet: older than the run), see
        :func:`agentd.recovery.max_ages`.
    """

    __slots__ = ("k", "s", "layout", "aw", "mask", "sample_t_ns", "u_t_ns", "u", "stale",
                 "unexpected", "stale_ticks")

    def __init__(self, k: int, s: np.ndarray, layout: StateLayout, aw=None, mask: int = 0,
                 sample_t_ns=None, u_t_ns: int = -1, u=None, stale=None,
                 unexpected: int = 0, stale_ticks=None) -> None:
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
        self.stale_ticks = [0] * layout.L if stale_ticks is None else stale_ticks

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
        return self.s[lay.xi_at:lay.W_at]

    @xi.setter
    def xi(self, v) -> None:
        lay = self.layout
        self.s[lay.xi_at:lay.W_at] = v

    @property
    def W(self) -> np.ndarray:
        lay = self.layout
        return self.s[lay.W_at:lay.u_at].reshape(lay.L, lay.n0)

    @property
    def u_applied(self) -> np.ndarray:
        lay = self.layout
        return self.s[lay.u_at:lay.z_at]

    @u_applied.setter
    def u_applied(self, v) -> None:
        lay = self.layout
        self.s[lay.u_at:lay.z_at] = v

    @property
    def z(self) -> np.ndarray:
        lay = self.layout
        return self.s[lay.z_at:lay.size]

    def copy(self) -> "AgentState":
        return AgentState(
            k=self.k, s=self.s.copy(), layout=self.layout, aw=self.aw.copy(), mask=self.mask,
            sample_t_ns=list(self.sample_t_ns), u_t_ns=self.u_t_ns, u=self.u.copy(),
            stale=dict(self.stale), unexpected=self.unexpected,
            stale_ticks=list(self.stale_ticks),
        )

    def __repr__(self) -> str:
        return f"AgentState(k={self.k}, x={self.x!r}, xi={self.xi!r})"

