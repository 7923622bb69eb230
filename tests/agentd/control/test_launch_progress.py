"""The launcher's progress line, with and without a monitor on this machine."""

from __future__ import annotations

import time
from types import SimpleNamespace

from agentd.control.launch import _Launch
from agentd.control.plan import ProcessSpec, RestartPolicy
from agentd.control.supervisor import Supervisor


def _sup(*roles: str) -> Supervisor:
    specs = [ProcessSpec(r, ("true",), "together", restart=RestartPolicy("never"))
             for r in roles]
    return Supervisor(specs, spawner=None, clock=None, status=None, log_path=lambda r: "",
                      emit=lambda *a, **k: None)


def test_progress_without_a_monitor(capsys):
    # --roles router,viewer,1: a progress line is due when the sink was slow to start and
    # the epoch is more than one progress period away; no monitor, so none of its errors
    plan = SimpleNamespace(time_scale=20.0, duration=10.0)
    _Launch._progress(None, plan, _sup("router", "viewer", "agent1"), time.time_ns())
    line = capsys.readouterr().err.strip()
    assert line.startswith("t =     0 s of 10 (  0 %), ") and line.endswith(" s left"), line


def test_progress_with_the_monitors_errors(capsys):
    sup = _sup("monitor", "agent1")
    sup.phase = lambda role: {"progress": "monitor t=12.0 s: 1: |e_y| 0.2 |e_xi| 0.1"}
    _Launch._progress(None, SimpleNamespace(time_scale=1.0, duration=400.0), sup,
                      time.time_ns())
    assert capsys.readouterr().err.strip().endswith("s left; 1: |e_y| 0.2 |e_xi| 0.1")
