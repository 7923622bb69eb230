"""What an agent does across a gap (pure): staleness, catch-up, and its scheduled kills.

One rule for both drivers (``docs/faults-checkpoint.md``):

* **Staleness.**  A held in-link sample older than the link's ``max_age``
  (:func:`max_ages`) is *stale*: flagged in telemetry and counted, but still
  used, predicted with ``e^{A0 age}`` (exact for the leader's own motion).
* **Catch-up.**  An agent that was away (a late start, a restart from its
  checkpoint) is brought to the current tick by :func:`catch_up`: the model
  is stepped with an empty inbox and its outbox is dropped.  The plant keeps
  moving with the actuator holding the last applied input, the observer keeps
  predicting its held samples, as if alive but cut off from messages.
* **Kills.**  A ``kill`` fault of ``agent<i>`` (:func:`agent_kills`): the agent
  runs the ticks before ``t_kill``; its state reverts to its last checkpoint
  (the latest tick ``k < k_kill`` with ``k % ckpt_every == 0`` it ran); it is
  away on the ticks ``[k_kill, k_back)``; at ``k_back`` it catches up from the
  checkpoint and runs on.  ``k_kill = ceil(t_kill / dt)``, ``k_back =
  ceil(t_back / dt)`` (scenario time rounded to ns first).
* **Executed faults.**  A live run's supervisor records when each kill
  really happened and when the agent was back; :func:`read_executed` puts
  those times into the scenario's faults, so that ``agentd simulate`` predicts
  the run with the measured outage.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping

from mascore.files import read_document
from scenario.faults import Fault, process_kills, profile_changes, with_executed

__all__ = ["STALE_MARGIN", "max_ages", "checkpoint_every", "catch_up", "tick_at",
           "KillWindow", "agent_kills", "Outages", "read_executed"]

#: Scenario seconds added to a link's largest delay for its default ``max_age``.
STALE_MARGIN = 1.0
#: Checkpoints the offline driver keeps per agent with kills, so that a kill replays from
#: the (older) checkpoint the live agent restored.
KEEP_CHECKPOINTS = 32


def max_ages(scenario, agent_id: int, duration: float | None = None) -> tuple[float, ...]:
    """Per ``obs`` in-link of ``agent_id`` (in-neighbour order): the age past which
    its held sample is stale.

    ``scenario.runtime.max_age`` when set; else the link's largest delay over
    ``[0, duration]`` (default the scenario's duration; profile changes of the
    fault schedule included) plus :data:`STALE_MARGIN`.
    """
    rt = scenario.runtime
    srcs = [s for s, _ in scenario.in_neighbors(agent_id)]
    if rt.max_age is not None:
        return tuple(float(rt.max_age) for _ in srcs)
    horizon = rt.duration if duration is None else duration
    out = []
    for src in srcs:
        try:
            lk = scenario.link("obs", src, agent_id)
        except KeyError:
            out.append(math.inf)
            continue
        hi = lk.max_delay(horizon)
        jitter = lk.jitter.bound() if lk.jitter is not None else 0.0
        for _, prof in profile_changes(scenario.faults, lk.name):
            hi = max(hi, prof.bounds(horizon)[1] + jitter)
        out.append(hi + STALE_MARGIN)
    return tuple(out)


def checkpoint_every(period: float, dt: float) -> int:
    """Ticks between checkpoints: ``round(period / dt)``, at least 1."""
    return max(1, int(round(float(period) / float(dt))))


def tick_at(t: float, dt_ns: int) -> int:
    """The first tick at or after scenario time ``t`` (``ceil``, on integer ns)."""
    t_ns = int(round(float(t) * 1e9))
    return -(-t_ns // int(dt_ns))


def catch_up(model, state, k_target: int, dt_ns: int, beat=None):
    """Step ``state`` with an empty inbox up to tick ``k_target``, publishing nothing.

    The state is advanced in place (``model.step``'s rule) and returned, with
    the number of ticks stepped.  Tick ``k`` is at ``k * dt_ns * 1e-9``
    scenario seconds, as in both drivers, so the result is bit-identical to an
    agent that ran those ticks with nothing arriving.  ``beat()``, when given, is
    called once per step (the process' heartbeat, :mod:`mascore.status`).
    """
    n = 0
    step = model.step
    while state.k < k_target:
        state, _ = step(state.k * dt_ns * 1e-9, state, ())
        n += 1
        if beat is not None:
            beat()
    return state, n


# --------------------------------------------------------------------------- kills


@dataclass(frozen=True)
class KillWindow:
    """One kill of an agent on the tick grid.

    Attributes
    ----------
    index : int
        The fault's index in the scenario's ``[[faults]]``.
    agent : int
        The killed agent.
    at, back : float
        Scenario seconds of the kill and of the return (``inf``: never back).
    k_kill, k_back : int
        The first tick not run, the first tick run again (``k_back`` None:
        never back).
    skipped : bool
        The kill falls while the agent is still away from an earlier kill
        (a dead process cannot be killed): it does nothing.
    k_ckpt : int or None
        The tick of the checkpoint the live agent restored (measured: its
        checkpoint writer may lag behind the schedule on a loaded host); None:
        its last checkpoint before ``k_kill``.
    """

    index: int
    agent: int
    at: float
    back: float
    k_kill: int
    k_back: int | None
    skipped: bool = False
    k_ckpt: int | None = None

    def away(self, k: int) -> bool:
        return not self.skipped and self.k_kill <= k and (self.k_back is None or k < self.k_back)


def agent_kills(faults: Iterable[Fault], dt_ns: int) -> dict[int, tuple[KillWindow, ...]]:
    """The kill windows of every agent targeted by a ``kill`` fault (netem and
    router kills are not the agents' business: left out)."""
    out: dict[int, list[KillWindow]] = {}
    for f in process_kills(faults):
        if not f.target.startswith("agent"):
            continue
        i = int(f.target[5:])
        back = f.start + f.down
        kb = tick_at(back, dt_ns) if math.isfinite(back) else None
        kc = tick_at(f.restored, dt_ns) if f.restored is not None else None
        w = KillWindow(f.index, i, f.start, back, tick_at(f.start, dt_ns), kb, k_ckpt=kc)
        prev = [p for p in out.get(i, ()) if not p.skipped]
        if prev and (prev[-1].k_back is None or w.k_kill < prev[-1].k_back):
            w = replace(w, skipped=True)
        if w.k_back is not None and w.k_back <= w.k_kill:
            w = replace(w, k_back=w.k_kill + 1)        # away for one tick at least
        out.setdefault(i, []).append(w)
    return {i: tuple(ws) for i, ws in out.items()}


# --------------------------------------------------------------------------- executed faults


def read_executed(path: str | pathlib.Path, faults: Iterable[Fault]) -> tuple[Fault, ...]:
    """The scenario's ``faults`` with the kills as a live run executed them.

    ``path`` is the supervisor's ``faults.json`` (``--faults-executed``), checked
    and applied by :func:`scenario.faults.with_executed`: each kill gets its measured
    ``at`` and ``down = back - at``.  One-line :class:`ConfigError` naming the
    file, the entry and the field.
    """
    doc = read_document(path, "json", "executed faults")
    return with_executed(faults, doc, where=str(path))


class Outages:
    """The offline driver's side of the kill rule: who is away, their checkpoints.

    Call :meth:`begin_tick` at the start of every tick ``k`` (before the
    deliveries): it kills (the state reverts to the agent's last checkpoint),
    brings back (:func:`catch_up` from that checkpoint to ``k``) and takes the
    checkpoints of the agents with kills (a copy of the state at the ticks
    ``k % every == 0`` it runs).  While an agent is :attr:`away`, the driver
    neither steps it nor records its telemetry, and counts what is delivered to
    it as :meth:`lost`.

    Parameters
    ----------
    windows : dict of int to tuple of KillWindow
        :func:`agent_kills`.
    models : dict of int to model
        The agents' models (for the catch-up).
    every : int
        Ticks between checkpoints (:func:`checkpoint_every`).
    dt_ns : int
    """

    def __init__(self, windows: Mapping[int, tuple[KillWindow, ...]], models: Mapping,
                 every: int, dt_ns: int) -> None:
        self.windows = windows
        self.models = models
        self.every = max(1, int(every))
        self.dt_ns = int(dt_ns)
        self.away: set[int] = set()
        self._ckpt: dict[int, Any] = {}
        self._older: dict[int, list] = {}             # agent -> its recent checkpoints
        self._events: dict[int, list[tuple[str, KillWindow, int]]] = {}
        self._now: dict[int, int] = {}                # agent -> index of its current window
        self.records = [{"index": w.index, "agent": w.agent, "at": w.at, "back": w.back,
                         "skipped": w.skipped, "checkpoint_t": None, "rejoined_at": None,
                         "lost": 0, "caught_up_ticks": 0} for ws in windows.values() for w in ws]
        r = 0
        for ws in windows.values():
            for w in ws:
                if not w.skipped:
                    self._events.setdefault(w.k_kill, []).append(("kill", w, r))
                    if w.k_back is not None:
                        self._events.setdefault(w.k_back, []).append(("back", w, r))
                r += 1

    def begin_tick(self, k: int, states, index: Mapping[int, int] | None = None) -> None:
        """Transitions of tick ``k``, then checkpoints.

        ``states[index[i]]`` is agent ``i``'s state (``index`` None: ``states[i]``).
        """
        for what, w, r in self._events.get(k, ()):
            i = w.agent
            j = i if index is None else index[i]
            if what == "kill":
                ck = self._ckpt.get(i, states[j])      # killed before its first tick
                if w.k_ckpt is not None:               # the one the live agent restored
                    ck = next((c for c in reversed(self._older.get(i, ())) if c.k <= w.k_ckpt),
                              ck)
                states[j] = ck.copy()
                self.away.add(i)
                self._now[i] = r
                self.records[r]["checkpoint_t"] = ck.k * self.dt_ns / 1e9
            else:
                states[j], n = catch_up(self.models[i], states[j], k, self.dt_ns)
                self.records[r]["caught_up_ticks"] = n
                self.records[r]["rejoined_at"] = k * self.dt_ns / 1e9
                self.away.discard(i)
        if k % self.every == 0:
            for i in self.windows:
                if i not in self.away:
                    c = states[i if index is None else index[i]].copy()
                    self._ckpt[i] = c
                    older = self._older.setdefault(i, [])
                    older.append(c)
                    del older[:-KEEP_CHECKPOINTS]

    def lost(self, i: int) -> None:
        """A message delivered to agent ``i`` while it is away."""
        self.records[self._now[i]]["lost"] += 1
