"""agentd: the agents of a run — a pure per-tick model and its drivers.

``agentd.model`` (pure: plant, observer, control law), ``agentd.daemon`` (the
real-time driver over Zenoh), ``agentd.monitor`` (tracking errors and the run
summary), ``agentd.simulate`` (the offline driver), ``agentd.summary``,
``agentd.rrlog`` (Rerun logging).  Importing ``agentd`` imports neither Zenoh
nor Rerun; the network and logging modules import them lazily.
"""
