"""An independent continuous-time reference for the paper's closed loop.

It integrates the delay differential equations of the paper directly,

    x_i'  = A_i x_i + B_i u_i(s_u(t)) + v_i(t)
    u_i   = K1_i x_i + K2_i xi_i
    xi_i' = A0 xi_i + eps sum_j a_ij [ e^{A0 (t - s_ij(t))} xi_j(s_ij(t)) - xi_i ]
    x0'   = A0 x0          (xi_0 := x0)

with a dense history: a fixed-step classical Runge-Kutta method of steps whose
delayed arguments are read from the stored solution by cubic Hermite
interpolation (the stored state and its derivative at every step).  Over a
chunk shorter than half the shortest delay every delayed argument lies in the
history already computed, so the chunk's delayed terms are evaluated at once
and the steps inside it integrate a linear system with known forcing.  It reads
the scenario TOML itself and evaluates the delay profiles from their tables,
and shares no code with ``agentd.model`` (whose tick is a matrix exponential
on a sampled grid) or with netem's scheduler; only the gains come from the
design.

The delayed argument ``s(t)`` of each link follows its semantics:

- ``"paper"`` (the paper's model, evaluated at the receive time):
  ``s(t) = t - tau(t)``;
- ``"network"`` (release at ``t_s + tau(t_s)``, the freshest delivered sample
  kept): ``s(t) = max {s >= 0 : s + tau(s) <= t}``, which jumps forward where
  ``s + tau(s)`` is not monotone.

A link whose ``s(t)`` does not exist yet (before its first sample) contributes
nothing (the observer term is left out, the input is zero), as in the runtime.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg


def _sin_profile(table: dict, name: str):
    """``tau(t)`` and ``tau`` on arrays, from a ``sin``/``cos``/``constant``/``sum`` table."""
    kind = table["kind"]
    if kind == "constant":
        v = float(table["value"])
        return lambda t: np.full_like(np.asarray(t, dtype=float), v)
    if kind in ("sin", "cos"):
        off, amp = float(table.get("offset", 0.0)), float(table.get("amp", 0.0))
        om, ph = float(table.get("omega", 1.0)), float(table.get("phase", 0.0))
        f = np.sin if kind == "sin" else np.cos
        return lambda t: off + amp * f(om * np.asarray(t, dtype=float) + ph)
    if kind == "sum":
        parts = [_sin_profile(p, name) for p in table["terms"]]
        return lambda t: sum(p(t) for p in parts)
    raise ValueError(f"{name}: profile kind {kind!r} is not supported by the reference")


class _Argument:
    """``s(t)`` of one link, for one semantics, on an array of times (NaN before the
    link's first sample)."""

    def __init__(self, tau, semantics: str, horizon: float, fine: float = 1e-3) -> None:
        self.tau, self.semantics = tau, semantics
        if semantics == "network":
            s = np.arange(0.0, horizon + fine, fine)
            g = s + np.maximum(tau(s), 0.0)
            self.s, self.g = s, g
            # suffix minimum of g: the largest k with g[k] <= t is the largest k with
            # suffmin[k] <= t, and suffmin is nondecreasing, so a binary search finds it.
            self.suffmin = np.minimum.accumulate(g[::-1])[::-1]
        elif semantics != "paper":
            raise ValueError(f"semantics must be 'paper' or 'network', got {semantics!r}")

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.semantics == "paper":
            s = t - np.maximum(self.tau(t), 0.0)
            return np.where(s >= 0.0, s, np.nan)
        k = np.searchsorted(self.suffmin, t, side="right") - 1
        out = np.full(t.shape, np.nan)
        ok = k >= 0
        k = np.clip(k, 0, self.s.size - 2)
        g0, g1 = self.g[k], self.g[k + 1]
        # g crosses t between s[k] and s[k+1] where it rises there: the linear crossing.
        rising = g1 > g0
        frac = np.where(rising, (t - g0) / np.where(rising, g1 - g0, 1.0), 0.0)
        val = self.s[k] + np.clip(frac, 0.0, 1.0) * (self.s[k + 1] - self.s[k])
        out[ok] = val[ok]
        return out


@dataclass(frozen=True)
class Reference:
    """The reference solution on its grid.

    Attributes
    ----------
    t : ndarray (m,)
    x0 : ndarray (m, n)
    y0 : ndarray (m, q)
    x, xi, y : dict of int to ndarray
        Per follower, ``(m, n_i)``, ``(m, n)``, ``(m, q)``.
    """

    t: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    x: dict
    xi: dict
    y: dict

    def tracking_norm(self, i: int) -> np.ndarray:
        return np.linalg.norm(self.y[i] - self.y0, axis=1)

    def observer_norm(self, i: int) -> np.ndarray:
        return np.linalg.norm(self.xi[i] - self.x0, axis=1)


def integrate(scenario_path: str | Path, gains: dict[int, tuple[np.ndarray, np.ndarray]],
              semantics: str | dict[tuple[str, int, int], str] = "paper", *,
              h: float = 0.005, duration: float | None = None) -> Reference:
    """Integrate the scenario's closed loop in continuous time.

    Parameters
    ----------
    scenario_path : path
        A ``mas-scenario`` TOML file.
    gains : dict
        ``i -> (K1_i, K2_i)`` for every follower.
    semantics : str or dict
        ``"paper"`` or ``"network"`` for every link, or per ``(kind, src, dst)``.
    h : float
        Step (scenario seconds).
    duration : float, optional
        Default the scenario's ``runtime.duration``.
    """
    doc = tomllib.loads(Path(scenario_path).read_text())
    T = float(duration if duration is not None else doc.get("runtime", {}).get("duration", 400.0))
    A0 = np.array(doc["leader"]["A"], dtype=float)
    C0 = np.array(doc["leader"]["C"], dtype=float)
    n = A0.shape[0]
    eps = float(doc.get("observer", {}).get("epsilon", 0.3))
    fol = sorted(doc["followers"], key=lambda f: f["id"])
    ids = [int(f["id"]) for f in fol]
    A = {f["id"]: np.array(f["A"], dtype=float) for f in fol}
    B = {f["id"]: np.array(f["B"], dtype=float) for f in fol}
    C = {f["id"]: np.array(f["C"], dtype=float) for f in fol}

    def disturbance(f):
        d = f.get("disturbance")
        if not d:
            return None
        vec = np.array([term["vector"] for term in d["terms"]], dtype=float)
        om = np.array([term.get("omega", 1.0) for term in d["terms"]], dtype=float)
        ph = np.array([term.get("phase", 0.0) for term in d["terms"]], dtype=float)
        return float(d["start"]), float(d["stop"]), vec, om, ph

    dist = {f["id"]: disturbance(f) for f in fol}

    # State layout: [x0 | x_i, xi_i for each follower].
    off: dict[tuple[str, int], slice] = {("x", 0): slice(0, n)}
    pos = n
    for i in ids:
        off[("x", i)] = slice(pos, pos + A[i].shape[0])
        pos += A[i].shape[0]
        off[("xi", i)] = slice(pos, pos + n)
        pos += n
    size = pos

    def sem(kind: str, src: int, dst: int) -> str:
        return semantics if isinstance(semantics, str) else semantics[(kind, src, dst)]

    profiles = {(lk["kind"], int(lk["src"]), int(lk["dst"])): lk["profile"] for lk in doc["links"]}
    obs_in: dict[int, list] = {i: [] for i in ids}
    for e in doc["graph"]["edges"]:
        src, dst, w = int(e["src"]), int(e["dst"]), float(e.get("weight", 1.0))
        key = ("obs", src, dst)
        arg = _Argument(_sin_profile(profiles[key], str(key)), sem(*key), T + 1.0)
        obs_in[dst].append((src, w, arg))
    act = {i: _Argument(_sin_profile(profiles[("act", i, i)], f"act {i}"), sem("act", i, i), T + 1.0)
           for i in ids}
    K1 = {i: np.asarray(gains[i][0], dtype=float) for i in ids}
    K2 = {i: np.asarray(gains[i][1], dtype=float) for i in ids}

    m = int(math.floor(T / h + 1e-9)) + 1
    # Every right-hand side is evaluated on the half-step grid tt (RK4's stages).
    tt = np.arange(2 * m - 1) * (h / 2)
    Z = np.zeros((m, size))          # the dense history: states ...
    F = np.zeros((m, size))          # ... and their derivatives at the grid points
    z = np.zeros(size)
    z[off[("x", 0)]] = doc["leader"]["x0"]
    for f in fol:
        z[off[("x", f["id"])]] = f["x0"]       # xi_i(0) = 0

    # The linear part: x0' = A0 x0, x_i' = A_i x_i, xi_i' = A0 xi_i - eps (sum of the
    # weights of the links that have a sample) xi_i; the rest is forcing.
    M = np.zeros((size, size))
    M[off[("x", 0)], off[("x", 0)]] = A0
    for i in ids:
        M[off[("x", i)], off[("x", i)]] = A[i]
        M[off[("xi", i)], off[("xi", i)]] = A0
    coupling = np.zeros((tt.size, size))
    delayed = []                     # (target block, source block, s(tt), matrix per tt or None)
    min_age = np.inf
    for i in ids:
        s_act = act[i](tt)
        delayed.append(("act", i, s_act))
        for src, w, arg in obs_in[i]:
            s_obs = arg(tt)
            valid = ~np.isnan(s_obs)
            coupling[valid, off[("xi", i)]] -= eps * w
            delayed.append(("obs", (i, src, w), s_obs))
        for _, _, sv in delayed[-1 - len(obs_in[i]):]:
            ages = tt - sv
            if np.any(~np.isnan(ages)):
                min_age = min(min_age, float(np.nanmin(ages)))
    forcing_dist = np.zeros((tt.size, size))
    for i in ids:
        dd = dist[i]
        if dd is not None:
            on = (dd[0] <= tt) & (tt < dd[1])
            forcing_dist[on, off[("x", i)]] = np.sin(np.outer(tt[on], dd[3]) + dd[4]) @ dd[2]
    # Method of steps: over a chunk shorter than the shortest delay, every delayed
    # argument lies in the history already computed, so the chunk's forcing is known.
    chunk = int(math.floor(min_age / 2 / h))
    if chunk < 1:
        raise ValueError(f"the shortest delay {min_age:g} s needs a step below {min_age / 2:g} s")

    def hermite(sv: np.ndarray, block: slice) -> np.ndarray:
        j = np.clip(np.floor(sv / h).astype(int), 0, m - 2)
        u = (sv / h - j)[:, None]
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
        return (h00 * Z[j, block] + h10 * h * F[j, block]
                + h01 * Z[j + 1, block] + h11 * h * F[j + 1, block])

    w_eig, V = np.linalg.eig(A0)
    diagonal = np.linalg.cond(V) < 1e8
    Vi = np.linalg.inv(V) if diagonal else None

    def transition(ages: np.ndarray) -> np.ndarray:
        if diagonal:
            return np.einsum("ij,aj,jk->aik", V, np.exp(np.outer(ages, w_eig)), Vi).real
        return np.stack([scipy.linalg.expm(A0 * a) for a in ages])

    k = 0
    while k < m:
        k_end = min(m, k + chunk)
        lo, hi = 2 * k, min(2 * k_end + 1, tt.size)   # half-grid indices of the chunk
        force = forcing_dist[lo:hi].copy()
        for kind, who, sv_all in delayed:
            sv = sv_all[lo:hi]
            valid = ~np.isnan(sv)
            if not np.any(valid):
                continue
            sv_v = sv[valid]
            if kind == "act":
                i = who
                u = (hermite(sv_v, off[("x", i)]) @ K1[i].T
                     + hermite(sv_v, off[("xi", i)]) @ K2[i].T)
                force[np.flatnonzero(valid), off[("x", i)]] += u @ B[i].T
            else:
                i, src, w = who
                blk = off[("x", 0)] if src == 0 else off[("xi", src)]
                pred = np.einsum("aij,aj->ai", transition(tt[lo:hi][valid] - sv_v),
                                 hermite(sv_v, blk))
                force[np.flatnonzero(valid), off[("xi", i)]] += eps * w * pred
        coup = coupling[lo:hi]
        for kk in range(k, k_end):
            a = 2 * (kk - k)
            Z[kk] = z
            F[kk] = M @ z + coup[a] * z + force[a]
            if kk == m - 1:
                break
            k1 = F[kk]
            zz = z + h / 2 * k1
            k2 = M @ zz + coup[a + 1] * zz + force[a + 1]
            zz = z + h / 2 * k2
            k3 = M @ zz + coup[a + 1] * zz + force[a + 1]
            zz = z + h * k3
            k4 = M @ zz + coup[a + 2] * zz + force[a + 2]
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        k = k_end

    t = np.arange(m) * h
    x0 = Z[:, off[("x", 0)]]
    return Reference(
        t=t, x0=x0, y0=x0 @ C0.T,
        x={i: Z[:, off[("x", i)]] for i in ids},
        xi={i: Z[:, off[("xi", i)]] for i in ids},
        y={i: Z[:, off[("x", i)]] @ C[i].T for i in ids},
    )
