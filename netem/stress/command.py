"""The ``netem stress`` command: one run beside its floor, or the ceiling search.

Exit codes: 0 within every budget given, 1 a budget broken (``--budget-p99-ms``,
``--budget-p50-ms``, unexpected loss, ``--budget-ratio``), 2 bad input (raised
as :class:`mascore.errors.ConfigError` before anything runs).  ``--ceiling``
is a measurement: it exits 0 once the search is done.
"""

from __future__ import annotations

import argparse
import json

from mascore.errors import ConfigError
from netem.stress.ceiling import Criteria, search_ceiling
from netem.stress.orchestrate import run_paired, run_stress
from netem.stress.paired import Paired, check_ratio_options, result_json
from netem.stress.report import StressResult
from netem.stress.spec import StressConfig

__all__ = ["stress_main", "config_from_args"]


def config_from_args(args: argparse.Namespace) -> StressConfig:
    """The parsed command line's :class:`StressConfig` (validated)."""
    return StressConfig.from_options(
        links=args.links, rate=args.rate, payload=args.payload, profile=args.profile,
        duration=args.duration, shards=args.shards, warmup=args.warmup, direct=args.direct,
        port=args.port, rt_priority=args.rt_priority, spin_us=args.spin_us,
        receive=args.receive, nice=args.nice, jitter=args.jitter, loss=args.loss,
        duplicate=args.duplicate, ordering=args.ordering, segment=args.segment,
        verbose=args.verbose)


def _shard_totals(res: StressResult) -> list[str]:
    out = []
    for shard, d in sorted(res.proxy_stats.items()):
        tot = {k: sum(s[k] for s in d["links"].values())
               for k in ("in", "out", "dropped_loss", "duplicated", "dropped_overflow",
                         "reordered", "malformed")}
        out.append(f"  proxy {shard}: " + ", ".join(f"{k} {v}" for k, v in tot.items()))
    return out


def _ceiling_main(args: argparse.Namespace, cfg: StressConfig, floor: bool) -> int:
    if cfg.direct:
        raise ConfigError("--ceiling: ramps the proxy's rate; not with --direct")
    crit = Criteria(p99_ms=args.ceiling_p99_ms, budget_ratio=args.budget_ratio)
    found = search_ceiling(cfg, crit, start=args.ceiling_from, with_floor=floor,
                           on_step=lambda s: print(s.line(), flush=True))
    print(found.report())
    if args.json:
        print(json.dumps(found.to_json()))
    return 0


def stress_main(args: argparse.Namespace) -> int:
    """Run ``netem stress`` for the parsed command line; print the report; the exit code."""
    cfg = config_from_args(args)
    floor = not (args.no_floor or cfg.direct)
    check_ratio_options(cfg, floor=floor, budget_ratio=args.budget_ratio)
    if args.ceiling:
        return _ceiling_main(args, cfg, floor)
    pair: Paired | None = None
    if floor:
        pair = run_paired(cfg)
        print(pair.floor.report(), flush=True)
        res = pair.proxy
    else:
        res = run_stress(cfg)
    print(res.report())
    for ln in _shard_totals(res):
        print(ln)
    if pair is not None:
        print(pair.summary())
    if args.json:
        print(json.dumps(pair.to_json() if pair is not None else result_json(res)))
    ok = res.ok(args.budget_p99_ms, args.budget_p50_ms)
    verdict = "within" if ok else "BROKEN:"
    print(f"budget p99 <= {args.budget_p99_ms:g} ms"
          + (f", p50 <= {args.budget_p50_ms:g} ms" if args.budget_p50_ms is not None else "")
          + f", no unexpected loss: {verdict} {'ok' if ok else 'see above'}")
    if args.budget_ratio is not None and pair is not None:
        within = pair.within_ratio(args.budget_ratio)
        print(f"budget ratio p99 <= {args.budget_ratio:g}x the floor's: "
              + ("within ok" if within else
                 f"BROKEN: the proxy's p99 {res.p99_ms:.3f} ms is {pair.ratio_p99:.2f}x the "
                 f"floor's {pair.floor.p99_ms:.3f} ms"
                 + (f" (and the floor lost {pair.floor.lost})" if pair.floor.lost else "")))
        ok = ok and within
    return 0 if ok else 1
