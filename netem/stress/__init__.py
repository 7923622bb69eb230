"""``netem stress``: the proxy alone against synthetic traffic over real Zenoh sessions.

What runs (all on loopback, on a free port):

* ``--shards N`` proxy processes, each a real ``netem run`` on a generated
  scenario of ``--links L`` links ``obs/k/k+1`` (k = 0..L-1) with the
  ``--profile`` delay, sharded by receiver.  With one shard the proxy *is* the
  run's Zenoh router (``netem run --listen``, as in ``deploy/run_cluster.sh``):
  ``publisher -> proxy -> receiver``, two Zenoh hops.  Several shards are
  clients of a standalone router process (:mod:`netem.stress.router`; one
  router must route between processes that each serve some links only):
  ``publisher -> router -> proxy -> router -> receiver``, four hops;
* one publisher process sending ``--rate`` messages per second in total,
  round-robin over the links' senders, each stamped with its send time;
* a subscriber on every link key, in this process, which timestamps each
  arrival first thing in the Zenoh callback (and decodes after the run).

The floor (default; ``--no-floor`` skips it) is measured in the same run:
the bare transport at the same rate, links, payload, duration and warmup,
``publisher -> router -> receiver`` through a standalone router process, no
proxy work (:mod:`netem.stress.paired`), the publisher alternating between the
two paths in short segments, the floor first (:mod:`netem.stress.schedule`).
The report sets the proxy's p50 / p99 beside the floor's with their ratios;
``--budget-ratio R`` fails the run when the proxy's p99 exceeds R times the
floor's.
``--ceiling`` ramps the rate instead (:mod:`netem.stress.ceiling`).

Impairments: ``--jitter``, ``--loss``, ``--duplicate`` and ``--ordering`` put
the same keys on every generated link, in the forms of the scenario's link
table (:func:`scenario.links.parse_link_field`; JSON where a table is needed),
e.g. ``--loss '{"model": "bernoulli", "p": 0.1}' --duplicate 0.05``.

Accounting: a message the proxy drops for the configured loss is not a
failure.  ``lost`` is the *unexpected* loss, ``sent - received -
dropped_loss`` with ``dropped_loss`` from the proxies' own stats (their last
publication, at exit), and the receiver must get exactly the copies the
proxies report as ``duplicated``; the report sets the loss and duplication
observed against the configured ones.

The release error of a message is *receiver time minus target*, the target
being ``wall_of(t_s + tau(t_s))`` recomputed from the profile (under
``--ordering fifo``: at least the previous message's target); it includes the
proxy's timing, two Zenoh hops and the subscriber's callback.  Messages sent
in the first ``--warmup`` seconds are left out of the error percentiles (not
out of the loss count).  With ``--jitter`` the receiver cannot know a
message's target, so the error reported is the proxies' own (publish time
minus each message's target, jitter included, from their stats: the worst
link's p50 / p99 over its last 8192 releases, warmup included, the hop to the
receiver not); the report says which error it gives.  The run fails (exit 1)
when p99 exceeds ``--budget-p99-ms`` (default 1 ms), p50 exceeds
``--budget-p50-ms`` (if set), or any message or copy is lost unexpectedly.

``--direct`` runs the floor alone: the subscriber listens to the raw keys and
the error is receiver time minus send time, i.e. plain Zenoh pub/sub latency.

Modules: :mod:`~netem.stress.spec` (the options: profile, impairments,
:class:`StressConfig`), :mod:`~netem.stress.scenario` (the generated scenario
file), :mod:`~netem.stress.orchestrate` (the processes, :func:`run_stress`),
:mod:`~netem.stress.router` (the standalone router),
:mod:`~netem.stress.analyse` (the accounting), :mod:`~netem.stress.report`
(:class:`StressResult`, its verdict and report), :mod:`~netem.stress.paired`
(the floor and the ratio), :mod:`~netem.stress.ceiling` (the ceiling search)
and :mod:`~netem.stress.command` (the command).  The argument parser is in
:mod:`netem.cli`.
"""

from __future__ import annotations

from netem.stress.analyse import RunReadings, analyse
from netem.stress.ceiling import Ceiling, Criteria, search_ceiling
from netem.stress.orchestrate import free_port, run_paired, run_stress
from netem.stress.paired import Paired, floor_config
from netem.stress.report import StressResult
from netem.stress.scenario import scenario_toml
from netem.stress.spec import (Impairments, StressConfig, describe_table, parse_impairments,
                               parse_profile_spec)

#: The former private name, still imported by tests/netem/test_proxy.py.
_scenario_toml = scenario_toml

__all__ = ["StressConfig", "StressResult", "Impairments", "RunReadings", "run_stress",
           "parse_profile_spec", "parse_impairments", "describe_table", "analyse",
           "scenario_toml", "free_port", "Paired", "floor_config", "run_paired",
           "Ceiling", "Criteria", "search_ceiling"]
