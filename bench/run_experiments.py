"""Run the shipped experiments and write their results into docs/experiments.md.

    python bench/run_experiments.py [--live] [--doc docs/experiments.md] [--figures DIR]
                                    [--only NAME] [--out experiments]

For each experiment of deploy/experiments/ (but the smoke one) it runs the simulate
backend (at the experiment's time scale, and the margins also at time scale 1) and, with
``--live``, the live backend (the loss map: only its spot-check points). Each run goes
through ``agentd experiment`` itself (its Python entry point), so the tables are what that
command writes; an interrupted invocation continues from the experiments' journals. It then
replaces the block between ``<!-- results: begin -->`` and ``<!-- results: end -->`` in
``--doc`` with the tables below and copies each figure to ``--figures``.
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agentd.experiment import main as experiment  # noqa: E402
from agentd.experiment.figure import draw  # noqa: E402
from agentd.experiment.spec import load_experiment  # noqa: E402

EXP = ROOT / "deploy" / "experiments"
MARGINS = ("paper_a_constant_input_delay", "paper_a_input_delay")
MAP = "paper_a_loss_map"
#: The loss map's live spot-checks: (loss, amplitude) = (0, 0), (0.1, 3), (0.2, 4), (0.3, 2),
#: (0.4, 3), (0.5, 5).
SPOT = [0, 9, 16, 20, 27, 35]


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _f(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _iv(lo: float, hi: float) -> str:
    if math.isnan(lo):
        return "diverges at the lower end"
    if math.isinf(hi):
        return f"> {lo:.3f}"
    return f"{lo:.3f} - {hi:.3f}"


def run(name: str, out: Path, live: bool) -> None:
    path = EXP / f"{name}.toml"
    exp = load_experiment(path)
    experiment(path, out=out / name / "simulate", progress=True)
    if name in MARGINS:
        experiment(path, out=out / name / "simulate-ts1", time_scale=1.0, figure=False)
    if live:
        experiment(path, backend="live", out=out / name / "live",
                   points=SPOT if name == MAP else None)
    print(f"{name}: done ({exp.time_scale:g} x)", file=sys.stderr)


def redraw(name: str, out: Path) -> Path | None:
    """The experiment's figure from its tables, with every backend's results beside."""
    exp = load_experiment(EXP / f"{name}.toml")
    if not (out / name / "simulate" / "runs.csv").is_file():
        return None
    gains = None
    if exp.bisect is not None:
        from design.api import design_scenario

        gains = design_scenario(exp.base, best_effort=True, margins=True, warn=lambda m: None)
    return draw(exp, out / name / "simulate", gains)


def margins_table(name: str, out: Path) -> list[str]:
    from design.api import design_scenario

    exp = load_experiment(EXP / f"{name}.toml")
    gains = design_scenario(exp.base, best_effort=True, margins=True, warn=lambda m: None)
    tables = {b: {int(r["follower"]): (_f(r["lo"]), _f(r["hi"]))
                  for r in _read(out / name / b / "margins.csv") if r["point"] == "0"}
              for b in ("simulate-ts1", "simulate", "live")}
    ts = exp.time_scale
    lines = [f"| follower | certified tau_bar | exact constant-delay margin | simulated, time "
             f"scale 1 | simulated, time scale {ts:g} | live, time scale {ts:g} | live - "
             "simulated (midpoints) | within max(0.05 s, 3 %) |", "|---" * 8 + "|"]
    for i in exp.base.ids:
        a = gains.agent(i)
        cert = f"{exp.base.design.tau_bar:g}" if a.certified else "not certified"
        exact = f"{a.margin.tau:.3f}" if a.margin is not None else "-"
        cells = []
        for b in ("simulate-ts1", "simulate", "live"):
            lo, hi = tables[b].get(i, (math.nan, math.nan))
            cells.append(_iv(lo, hi) if i in tables[b] else "not run")
        ok, diff = "-", "-"
        if i in tables["live"] and i in tables["simulate"]:
            (sl, sh), (ll, lh) = tables["simulate"][i], tables["live"][i]
            if all(math.isfinite(v) for v in (sl, sh, ll, lh)):
                d = (ll + lh) / 2 - (sl + sh) / 2
                diff = f"{d:+.3f}"
                ok = "yes" if abs(d) <= max(0.05, 0.03 * (sl + sh) / 2) else "no"
        lines.append(f"| {i} | {cert} | {exact} | " + " | ".join(cells) + f" | {diff} | {ok} |")
    live = _read(out / name / "live" / "runs.csv")
    if live:
        bad = sorted({r["step"] for r in live if r.get("kept_up") == "false"})
        lines.append("")
        lines.append(f"Live: {len({r['step'] for r in live})} runs at time scale {ts:g}; "
                     + (f"the host did not keep up in steps {', '.join(bad)} (not used to "
                        "move the bisection)" if bad else "the host kept up in every run")
                     + ".")
    return lines


def spot_table(out: Path) -> list[str]:
    sim = {(r["point"], r["follower"]): r for r in _read(out / MAP / "simulate" / "runs.csv")}
    live = _read(out / MAP / "live" / "runs.csv")
    if not live:
        return ["(no live spot-checks run: `python bench/run_experiments.py --live`)"]
    lines = ["| loss p | obs amplitude | follower | converged (simulated / live) | RMS last "
             "phase (simulated / live) | difference | host kept up |", "|---" * 7 + "|"]
    agree = total = within = 0
    for r in live:
        s = sim.get((r["point"], r["follower"]))
        if s is None:
            continue
        last = max(k for k in r if k.startswith("rms_"))
        a, b = _f(s[last]), _f(r[last])
        rel = abs(b - a) / a if a > 0 else math.nan
        total += 1
        agree += s["converged"] == r["converged"]
        within += rel <= 0.05
        lines.append(f"| {_f(r['links[kind=obs].loss.p']):g} | "
                     f"{_f(r['links[kind=obs].profile.amp']):g} | {r['follower']} | "
                     f"{s['converged']} / {r['converged']} | {a:.4g} / {b:.4g} | "
                     f"{100 * rel:.1f} % | {r.get('kept_up')} |")
    lines += ["", f"Same verdict in {agree} of {total} follower-points; RMS within 5 % in "
                  f"{within} of {total}."]
    return lines


def write_doc(doc: Path, figures: Path, out: Path) -> None:
    figures.mkdir(parents=True, exist_ok=True)
    body = []
    for name, title in ((MARGINS[0], "Paper (a), constant input delays"),
                        (MARGINS[1], "Paper (a), the paper's time-varying input delays")):
        body += [f"### {title}", "", f"`deploy/experiments/{name}.toml`; the largest "
                 "`tau_u` that converged, and the smallest that did not:", ""]
        body += margins_table(name, out)
        fig = redraw(name, out)
        if fig is not None:
            shutil.copyfile(fig, figures / f"{name}.png")
            body += ["", f"![{title}](figures/experiments/{name}.png)"]
        body.append("")
    body += ["### Paper (a), loss against the obs links' delay amplitude", "",
             f"`deploy/experiments/{MAP}.toml`: the map simulated, the live spot-checks on "
             "it (circles):", ""]
    fig = redraw(MAP, out)
    if fig is not None:
        shutil.copyfile(fig, figures / f"{MAP}.png")
        body += [f"![Loss against delay amplitude](figures/experiments/{MAP}.png)", ""]
    body += spot_table(out) + [""]
    text = doc.read_text()
    a, b = "<!-- results: begin -->\n", "<!-- results: end -->"
    i, j = text.index(a) + len(a), text.index(b)
    doc.write_text(text[:i] + "\n".join(body) + "\n" + text[j:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--live", action="store_true", help="also run the live backend")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "experiments.md")
    ap.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures" / "experiments")
    ap.add_argument("--out", type=Path, default=ROOT / "experiments")
    ap.add_argument("--only", choices=(*MARGINS, MAP))
    ap.add_argument("--no-run", action="store_true", help="only write the doc from the tables")
    a = ap.parse_args(argv)
    if not a.no_run:
        for name in (a.only,) if a.only else (*MARGINS, MAP):
            run(name, a.out, a.live)
    write_doc(a.doc, a.figures, a.out)
    print(f"wrote {a.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
