"""``design``: check a scenario, compute certified gains, bounds and delay margins.

Commands::

    design check SCENARIO [--least-squares] [--time-scale S] [--json]
    design gains SCENARIO -o FILE [--least-squares] [--best-effort] [--time-scale S] [--json]
    design bound SCENARIO [--search-varepsilon] [--tol TOL] [--varepsilon E] [--tau-hat T]
                          [--delta D] [--algorithm 1|2] [--chi C] [--json]
    design margin SCENARIO|GAINS [--json]
    design generate --followers N -o FILE [--types K] [--seed S] [--degree D]
                    [--duration T] [--tick-hz HZ] [--publish-hz HZ] [--name NAME]

Exit codes: 0 ok, 2 bad input (scenario, gains file, arguments), 3 infeasible
design or failed assumption.  Errors are one line on stderr; warnings and
progress go to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from mascore.errors import MasError

__all__ = ["cli", "main", "check_main", "gains_main", "bound_main", "margin_main",
           "generate_main"]


def _err(msg: str) -> None:
    print(f"design: error: {msg}", file=sys.stderr)


def _note(msg: str) -> None:
    print(f"design: {msg}", file=sys.stderr, flush=True)


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def _table(rows: list[list[str]], header: list[str]) -> str:
    cols = [header] + rows
    w = [max(len(str(r[k])) for r in cols) for k in range(len(header))]
    line = lambda r: "  ".join(str(c).ljust(w[k]) for k, c in enumerate(r)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(["-" * x for x in w])] + [line(r) for r in rows])


def _dump(doc) -> None:
    from mascore.jsonio import dumps

    print(dumps(doc, indent=1))


def _load(path: str):
    from scenario import load_scenario

    return load_scenario(path)


# ---------------------------------------------------------------------------

def check_main(scenario: str, *, least_squares: bool = False, as_json: bool = False,
               time_scale: float = 1.0) -> int:
    """``design check``: every assumption and every link's delays, one line each.

    Exit 3 if a fatal check fails.  An input delay beyond ``tau_bar`` or
    ``tau_hat`` is a warning: the gains can be designed, but not certified for
    the scenario (``design gains`` says which bound fails, with value and time).
    """
    from design.api import check_delays, check_scenario

    scn = _load(scenario)
    delays = check_delays(scn, time_scale=time_scale)
    res = check_scenario(scn, least_squares=least_squares or None, _delays=delays)
    fatal = [r for r in res if not r.ok and r.fatal]
    if as_json:
        _dump({"scenario": scn.name, "hash": scn.hash, "ok": not fatal,
               "checks": [{"name": r.name, "ok": r.ok, "fatal": r.fatal, "value": r.value,
                           "message": r.message} for r in res],
               "delays": [c.as_dict() for c in delays]})
    else:
        print(f"scenario {scn.name} ({scn.mode}, {scn.N} followers, hash {scn.hash[:12]})")
        for r in res:
            tag = "ok  " if r.ok else ("FAIL" if r.fatal else "WARN")
            print(f"  {tag}  {r.message}")
        if fatal:
            print(f"{len(fatal)} fatal check(s) failed: the design cannot proceed")
        elif any(not r.ok for r in res):
            print("all fatal checks pass (warnings above)")
        else:
            print("all checks pass")
    return 3 if fatal else 0


def gains_main(scenario: str, output: str, *, least_squares: bool = False,
               best_effort: bool = False, as_json: bool = False,
               time_scale: float = 1.0) -> int:
    """``design gains``: design and write the gains file.

    The ``status`` column is the LMI certificate at the design's ``tau_bar,
    tau_hat``; the ``delays`` column what it covers of the scenario's input
    delays (:mod:`design.delays`).
    """
    from design.api import design_scenario
    from design.gains import gains_to_dict, save_gains

    scn = _load(scenario)
    g = design_scenario(scn, least_squares=least_squares or None, best_effort=best_effort,
                        warn=lambda m: _note(f"warning: {m}"), time_scale=time_scale)
    save_gains(g, output)
    if as_json:
        _dump(gains_to_dict(g))
        return 0
    print(f"scenario {scn.name} -> {output}  (algorithm {scn.design.algorithm}, "
          f"tau_bar {scn.design.tau_bar:g}, tau_hat {scn.design.tau_hat:g}, "
          f"delta {scn.design.delta:g}, varepsilon {scn.design.varepsilon:g})")
    if g.flags:
        print(f"flags: {', '.join(g.flags)}")
    rows = []
    for a in g.agents:
        c, m, r = a.certificate, a.margin, a.regulator
        rows.append([str(a.id), a.plant_key[:8], a.status + ("+" + "+".join(a.flags)
                                                              if a.flags else ""),
                     a.coverage,
                     _fmt(c and c.max_eig_phi2), _fmt(c and c.gamma),
                     _fmt(c and c.lambda_min_P), _fmt(c and c.bound),
                     _fmt(c and c.closed_loop_max_re), _fmt(m and m.tau),
                     _fmt(r and r.residual, 2)])
    print(_table(rows, ["agent", "plant", "status", "delays", "maxeig(Phi2)", "gamma", "lmin(P)",
                        "bound", "maxRe(A+BK)", "margin", "reg.res"]))
    for a in g.agents:
        cov = a.certificate.delays if a.certificate is not None else None
        if cov is not None:
            print(f"delays[{a.id}]: {cov.link.message()}; gain checked at tau_bar' = "
                  f"{cov.sampled_tau_bar:.4g}, tau_hat' = {cov.sampled_tau_hat:g}: "
                  + ("passes" if cov.sampled_ok else "; ".join(cov.reasons)))
    for a in g.agents:
        print(f"K1[{a.id}] = {_mat(a.K1)}")
    return 0


def _mat(M) -> str:
    return "[" + "; ".join(" ".join(f"{x:+.4f}" for x in row) for row in M) + "]"


def bound_main(scenario: str, *, search: bool = False, tol: float = 1e-3,
               as_json: bool = False, overrides: dict | None = None) -> int:
    """``design bound``: largest certified tau_bar per plant type, beside exact margins.

    ``overrides`` replaces ``[design]`` parameters (tau_hat, delta, varepsilon,
    algorithm, chi) for this computation only; nothing is written.
    """
    from design.api import bound_scenario
    from design.exceptions import ConfigError

    scn = _load(scenario)
    ov = {k: v for k, v in (overrides or {}).items() if v is not None}
    for k, v in ov.items():
        if k != "algorithm" and not (math.isfinite(v) and (v > 0 or (k == "tau_hat" and v >= 0))):
            raise ConfigError(f"--{k.replace('_', '-')}: must be a positive number, got {v}")
    if ov:
        scn = scn.with_design(**ov)
    if scn.design.algorithm == 2 and scn.design.chi is None:
        raise ConfigError("--chi: required with --algorithm 2")
    d = scn.design
    bs = bound_scenario(scn, search=search, tol=tol, progress=_note)
    if as_json:
        _dump({"scenario": scn.name, "hash": scn.hash,
               "design": {"algorithm": d.algorithm, "tau_bar": d.tau_bar, "tau_hat": d.tau_hat,
                          "delta": d.delta, "varepsilon": d.varepsilon, "chi": d.chi},
               "plants": [b.as_dict() for b in bs]})
        return 0
    print(f"scenario {scn.name}: certified tau_bar (algorithm {d.algorithm}, tau_hat "
          f"{d.tau_hat:g}, delta {d.delta:g}) and exact constant-delay margins")
    rows = []
    for b in bs:
        mt = lambda m: _fmt(m.tau) if m is not None else "-"  # noqa: E731
        row = [",".join(map(str, b.followers)), f"{b.n}x{b.p}",
               f"{b.tau_bar:.4f} (eps {d.varepsilon:g})", mt(b.margin_at_bound),
               f"{mt(b.margin_at_design)} [{b.design_status}]"]
        if search:
            row += [f"{_fmt(b.search_tau_bar)} (eps {_fmt(b.search_varepsilon, 3)})",
                    mt(b.margin_at_search)]
        rows.append(row)
    hdr = ["followers", "n x p", "cert. tau_bar", "margin(K@bound)",
           f"margin(K@tau_bar={d.tau_bar:g})"]
    if search:
        hdr += ["cert. tau_bar, eps search", "margin(K@search)"]
    print(_table(rows, hdr))
    return 0


def margin_main(path: str, *, as_json: bool = False) -> int:
    """``design margin``: exact constant-delay margin of each follower's closed loop.

    ``path`` is a gains file (JSON, the stored ``A, B, K1`` are used) or a scenario
    (TOML, the gains are designed first).
    """
    from design.gains import gains_from_dict
    from design.margin import delay_margin

    p = Path(path)
    doc = None
    try:
        text = p.read_text()
    except OSError as exc:
        from design.exceptions import ConfigError
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
    if text.lstrip().startswith("{"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            from design.exceptions import GainsError
            raise GainsError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if doc is not None:
        g = gains_from_dict(doc, None, source=str(p))
    else:
        from design.api import design_scenario
        g = design_scenario(_load(path), best_effort=True, margins=False,
                            warn=lambda m: _note(f"warning: {m}"))
    out, cache = [], {}
    for a in g.agents:
        key = (a.A.tobytes(), a.B.tobytes(), a.K1.tobytes())
        if key not in cache:
            cache[key] = delay_margin(a.A, a.B @ a.K1)
        out.append((a, cache[key]))
    if as_json:
        _dump({"scenario": g.scenario_name, "hash": g.scenario_hash,
               "agents": [{"id": a.id, "gain_status": a.status, **m.as_dict()} for a, m in out]})
        return 0
    print(f"scenario {g.scenario_name}: exact delay margin of x' = A x + B K1 x(t - tau), "
          "constant tau")
    rows = [[str(a.id), a.status, m.status, _fmt(m.tau, 6), _fmt(m.omega, 6),
             _fmt(m.zero_delay_max_re)] for a, m in out]
    print(_table(rows, ["agent", "gain", "margin status", "tau_max", "omega", "maxRe(A+BK)"]))
    return 0


def generate_main(params, output: str) -> int:
    """``design generate``: write a scenario of N followers of K paper plant types.

    ``params`` is a :class:`design.generate.GenerateParams`; the file's header comment
    holds the command that makes it again (``-o`` aside: the file does not depend on it).
    """
    from design.generate import generate, scenario_toml

    doc = generate(params)
    n_edges = len(doc["graph"]["edges"])
    p = params
    command = (f"design generate --followers {p.followers} --types {p.types} --seed {p.seed} "
               f"--degree {p.degree:g} --duration {p.duration:g} --tick-hz {p.tick_hz:g} "
               f"--publish-hz {p.publish_hz:g}" + (f" --name {p.name}" if p.name else "")
               + (f" --publication {p.publication}" if p.publication != "aligned" else ""))
    header = (f"Generated by: {command}\n"
              f"{params.followers} followers of {params.types} paper plant type(s), "
              f"{n_edges} edges (mean in-degree {n_edges / params.followers:.3g}), "
              f"seed {params.seed} (design/generate.py)")
    text = scenario_toml(doc, header)
    p = Path(output)
    try:
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(p)
    except OSError as exc:
        from design.exceptions import ConfigError
        raise ConfigError(f"-o: cannot write {p} ({exc.strerror})") from None
    print(f"scenario {doc['name']} -> {output}  ({params.followers} followers, "
          f"{params.types} plant type(s), {n_edges} edges, seed {params.seed})")
    return 0


# ---------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (``design: error: ...``, exit 2), no usage dump."""

    def error(self, message: str):  # noqa: D102
        _err(message.splitlines()[0] if message else "bad arguments")
        sys.exit(2)


_TS_HELP = ("scenario seconds per wall-clock second of the run (agentd --time-scale, "
            "default 1): sets the actuation's publish period time_scale / publish_hz")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="design", description="Check a scenario, compute certified gains, "
                 "bounds and delay margins.", formatter_class=argparse.RawDescriptionHelpFormatter,
                 epilog="examples:\n"
                        "  design check deploy/scenarios/paper_a.toml\n"
                        "  design gains deploy/scenarios/paper_a.toml -o gains.json\n"
                        "  design bound deploy/scenarios/paper_a.toml --search-varepsilon\n"
                        "  design generate --followers 16 -o swarm.toml\n\n"
                        "exit codes: 0 ok, 2 bad input (scenario, gains file, arguments), 3 an "
                        "infeasible design or a failed assumption")
    from mascore.version import version_action

    ap.add_argument("--version", action=version_action("design"))
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check", help="check the paper's assumptions for a scenario")
    c.add_argument("scenario")
    c.add_argument("--least-squares", action="store_true",
                   help="accept least-squares regulator solutions (flag LSQ_APPROX)")
    c.add_argument("--time-scale", type=float, default=1.0, help=_TS_HELP)
    c.add_argument("--json", action="store_true", help="print the checks as JSON")
    g = sub.add_parser("gains", help="design the gains and write the gains file")
    g.add_argument("scenario")
    g.add_argument("-o", "--output", required=True, help="gains file to write (JSON)")
    g.add_argument("--least-squares", action="store_true",
                   help="accept least-squares regulator solutions (flag LSQ_APPROX)")
    g.add_argument("--best-effort", action="store_true",
                   help="where the LMIs cannot be certified, write the best-effort gain "
                        "flagged UNCERTIFIED instead of failing")
    g.add_argument("--time-scale", type=float, default=1.0, help=_TS_HELP)
    g.add_argument("--json", action="store_true", help="also print the gains summary as JSON")
    b = sub.add_parser("bound", help="largest certified tau_bar per plant type")
    b.add_argument("scenario")
    b.add_argument("--search-varepsilon", action="store_true",
                   help="also maximise the bound over the descriptor scalar varepsilon")
    b.add_argument("--tol", type=float, default=1e-3, help="bisection tolerance (default 1e-3)")
    b.add_argument("--tau-hat", type=float, help="override design.tau_hat")
    b.add_argument("--delta", type=float, help="override design.delta")
    b.add_argument("--varepsilon", type=float, help="override design.varepsilon")
    b.add_argument("--algorithm", type=int, choices=(1, 2), help="override design.algorithm")
    b.add_argument("--chi", type=float, help="override design.chi (algorithm 2)")
    b.add_argument("--json", action="store_true", help="print the bounds as JSON")
    m = sub.add_parser("margin", help="exact constant-delay margin of each closed loop")
    m.add_argument("path", help="a gains file (JSON) or a scenario (TOML)")
    m.add_argument("--json", action="store_true", help="print the margins as JSON")
    n = sub.add_parser("generate", help="write a scenario: N followers of K paper plant types "
                                        "on a random digraph (design/generate.py)")
    n.add_argument("--followers", type=int, required=True, metavar="N", help="N followers")
    n.add_argument("--types", type=int, default=3, metavar="K",
                   help="K paper plant types, 1..3 (follower i of type (i-1) %% K; default 3)")
    n.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seeds initial states, graph and delays (default 0)")
    n.add_argument("--degree", type=float, default=1.5, metavar="D",
                   help="mean in-degree of the followers, 1 (a tree) .. N (default 1.5)")
    n.add_argument("--duration", type=float, default=400.0, metavar="T",
                   help="runtime.duration, scenario seconds (default 400)")
    n.add_argument("--tick-hz", type=float, default=200.0, help="runtime.tick_hz (default 200)")
    n.add_argument("--publish-hz", type=float, default=100.0,
                   help="runtime.publish_hz (default 100)")
    n.add_argument("--name", help="the scenario's name (default gen-n<N>-k<K>-s<S>)")
    n.add_argument("--publication", choices=("aligned", "staggered"), default="aligned",
                   help="runtime.publication: aligned (default) or staggered (agent i "
                        "publishes on the ticks k = i mod tick_hz/publish_hz)")
    n.add_argument("-o", "--output", required=True, help="scenario file to write (TOML)")
    for a in (c, g, b, m):
        for act in a._actions:
            if act.dest in ("scenario", "path") and not act.help:
                act.help = "scenario file (TOML)"
    from mascore.version import subcommand_epilogs

    subcommand_epilogs(sub, {
        "check": "design check deploy/scenarios/paper_a.toml --time-scale 20",
        "gains": "design gains deploy/scenarios/paper_a.toml -o gains.json",
        "bound": "design bound deploy/scenarios/paper_a.toml --search-varepsilon",
        "margin": "design margin gains.json",
        "generate": "design generate --followers 16 --seed 1 -o swarm.toml",
    }, "exit codes: 0 ok, 2 bad input (scenario, gains file, arguments), 3 an infeasible "
       "design or a failed assumption")
    return ap



def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.cmd == "check":
            return check_main(args.scenario, least_squares=args.least_squares,
                              as_json=args.json, time_scale=_time_scale(args.time_scale))
        if args.cmd == "gains":
            return gains_main(args.scenario, args.output, least_squares=args.least_squares,
                              best_effort=args.best_effort, as_json=args.json,
                              time_scale=_time_scale(args.time_scale))
        if args.cmd == "bound":
            if not (args.tol > 0 and math.isfinite(args.tol)):
                _err(f"--tol: must be a positive number, got {args.tol}")
                return 2
            return bound_main(args.scenario, search=args.search_varepsilon, tol=args.tol,
                              as_json=args.json,
                              overrides={"tau_hat": args.tau_hat, "delta": args.delta,
                                         "varepsilon": args.varepsilon,
                                         "algorithm": args.algorithm, "chi": args.chi})
        if args.cmd == "margin":
            return margin_main(args.path, as_json=args.json)
        if args.cmd == "generate":
            from design.generate import GenerateParams

            params = GenerateParams(args.followers, args.types, args.seed, args.degree,
                                    args.duration, args.tick_hz, args.publish_hz, args.name,
                                    args.publication)
            return generate_main(params, args.output)
    except MasError as exc:
        _err(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        return exc.exit_code
    except KeyboardInterrupt:
        _err("interrupted")
        return 130
    return 2


def _time_scale(v: float) -> float:
    from mascore.validators import time_scale

    return time_scale(v, "--time-scale")


def cli() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
