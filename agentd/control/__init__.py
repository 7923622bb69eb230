"""The run's control plane: a declared plan of processes, and the supervisor that executes it.

- :mod:`agentd.control.plan`: the plan (every process, its argv, restart
  policy, readiness, stop order, watchdog; the ports and paths), built from
  the scenario and the options, printable with ``--plan``.
- :mod:`agentd.control.supervisor`: starts, watches and restarts the plan's
  processes through a process-spawner seam and an injected clock, executes the
  scheduled kills and pauses, and records every fault (planned or not) for the
  offline prediction.
- :mod:`agentd.control.launch`: ``agentd launch`` (``deploy/run_cluster.sh``):
  the run directory, certificates, gains, the start barrier, the summary, the
  prediction and the verdict.
"""
