"""Seeded per-link impairments: jitter, loss (Bernoulli, Gilbert-Elliott), duplication.

Each link owns one :class:`Impairment`, seeded from its :attr:`LinkSpec.seed`.
The seed is split with :class:`numpy.random.SeedSequence` into three
independent streams (loss, jitter, duplication), so switching jitter on does
not change which messages are lost, and a run is reproducible message for
message.  Random numbers are drawn in blocks (``BLOCK`` at a time) and consumed
one per call, which keeps the per-message cost well under a microsecond while
giving exactly the same sequence as drawing them one by one from the block.

Jitter is in scenario seconds and is added to ``tau(send time)`` by the
scheduler, which clips the total at zero (a message is never released before
it was sent).  The distributions are those of :class:`scenario.links.JitterSpec`:
uniform ``U(-s, s)``, normal ``N(0, s^2)``, Pareto ``s * Lomax(a)`` and
lognormal ``s * exp(g Z)`` (both heavy-tailed and non-negative), each
optionally capped at ``|jitter| <= cap``.

Gilbert-Elliott: the channel is in state good or bad; for each message the loss
is drawn with the current state's probability (``loss_good`` / ``loss_bad``),
then the state moves (good -> bad with ``p_gb``, bad -> good with ``p_bg``).
The chain starts in the good state.
"""

from __future__ import annotations

import numpy as np

from scenario.links import JitterSpec, LinkSpec, LossSpec

__all__ = ["Impairment", "sample_jitter", "BLOCK"]

BLOCK = 4096


def sample_jitter(spec: JitterSpec, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` jitter samples (scenario seconds) from ``spec``; pure given ``rng``."""
    s = spec.scale
    if spec.dist == "uniform":
        x = rng.uniform(-s, s, n)
    elif spec.dist == "normal":
        x = rng.normal(0.0, s, n) if s > 0 else np.zeros(n)
    elif spec.dist == "pareto":
        x = s * rng.pareto(float(spec.shape), n)
    else:  # lognormal
        x = s * rng.lognormal(0.0, float(spec.shape), n)
    if spec.cap is not None:
        np.clip(x, -spec.cap, spec.cap, out=x)
    return x


class _Block:
    """Values drawn ``BLOCK`` at a time from a generator function, handed out one by one."""

    __slots__ = ("_draw", "_buf", "_i")

    def __init__(self, draw) -> None:
        self._draw = draw
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._draw(BLOCK).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


class Impairment:
    """A link's random impairments, reproducible from its seed.

    Parameters
    ----------
    spec : LinkSpec
        Uses ``jitter``, ``loss``, ``duplicate`` and ``seed``.
    """

    def __init__(self, spec: LinkSpec) -> None:
        self.jitter_spec: JitterSpec | None = spec.jitter
        self.loss_spec: LossSpec | None = spec.loss
        self.p_dup = float(spec.duplicate)
        ss_loss, ss_jit, ss_dup = np.random.SeedSequence(spec.seed).spawn(3)
        self._loss_rng = np.random.default_rng(ss_loss)
        self._jit_rng = np.random.default_rng(ss_jit)
        self._dup_rng = np.random.default_rng(ss_dup)
        self._u_loss = _Block(self._loss_rng.random)
        self._u_dup = _Block(self._dup_rng.random)
        js = self.jitter_spec
        self._jit = _Block(lambda n: sample_jitter(js, self._jit_rng, n)) if js else None
        self.bad = False  # Gilbert-Elliott state
        #: True when the link has any impairment (the scheduler skips this object otherwise).
        self.active = bool(js is not None or self.loss_spec is not None or self.p_dup > 0)

    def continued(self, spec: LinkSpec) -> "Impairment":
        """The impairments of ``spec``, drawing on from this object's random streams.

        What a running link gets when its table changes without a new seed: the
        loss, jitter and duplication streams and the Gilbert-Elliott state carry on
        where they were, so a change does not replay draws already used.
        """
        new = Impairment(spec)
        new._loss_rng, new._u_loss = self._loss_rng, self._u_loss
        new._dup_rng, new._u_dup = self._dup_rng, self._u_dup
        # new._jit draws through new._jit_rng, i.e. from now on this generator.
        new._jit_rng = self._jit_rng
        if spec.jitter is not None and spec.jitter == self.jitter_spec:
            new._jit = self._jit  # same distribution: the samples drawn ahead stay valid
        new.bad = self.bad
        return new

    def lost(self) -> bool:
        """Whether the next message is lost (advances the loss stream)."""
        ls = self.loss_spec
        if ls is None:
            return False
        if ls.model == "bernoulli":
            return self._u_loss.next() < ls.p
        p = ls.loss_bad if self.bad else ls.loss_good
        lost = self._u_loss.next() < p
        u = self._u_loss.next()
        if self.bad:
            if u < ls.p_bg:
                self.bad = False
        elif u < ls.p_gb:
            self.bad = True
        return lost

    def jitter(self) -> float:
        """The next message's jitter in scenario seconds (0 without jitter)."""
        j = self._jit
        return j.next() if j is not None else 0.0

    def duplicated(self) -> bool:
        """Whether the next message is delivered twice (advances the duplication stream)."""
        if self.p_dup <= 0.0:
            return False
        return self._u_dup.next() < self.p_dup
