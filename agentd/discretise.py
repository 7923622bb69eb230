"""Exact discretisations of the agent model over one tick (pure functions).

The plant with a held input and a sinusoidal disturbance (:func:`plant_maps`),
the distributed observer with held predictions (:func:`observer_maps`), and
the prediction ``e^{A0 age}`` of a received sample (:class:`Prediction`).
Used by :mod:`agentd.model` and by the tests against closed forms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

__all__ = ["PlantMaps", "plant_maps", "ObserverMaps", "observer_maps", "Prediction"]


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


class Prediction:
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
            pos = self._pos
            if 0 <= m < len(pos):
                return pos[m]
            return self.power(m)
        self.off_grid += 1
        if self._small:
            return self.power(m).dot(_expm_small(self.A0 * r))
        return expm(self.A0 * age)

