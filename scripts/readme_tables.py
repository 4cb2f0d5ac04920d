"""Recompute every results table of README.md and of the pages in docs/ from the code, and write them in place.

Run:  python scripts/readme_tables.py            # rewrite the tables of README.md and docs/*.md
      python scripts/readme_tables.py --check    # exit 1 if any table differs
      python scripts/readme_tables.py --only bias conditioning

Each table sits in a page between ``<!-- table: NAME -->`` and ``<!-- /table -->``, once in all
the pages; this script owns what lies between the two markers. Every figure comes from a run of
the library made here, with the same settings as the commands the pages show, so no number in a
table is typed by hand. The speed tables (docs/speed.md) are measured by ``python scripts/bench.py``
and are not rewritten here (machine-bound).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np

from accfb_mujoco.numerics.equations import EQUATION_SETS, condition_numbers
from accfb_mujoco.numerics.metrics import error_figures, markdown_table
from accfb_mujoco.simulation.compare import metrics_table
from accfb_mujoco.simulation.figures import FIGURES
from accfb_mujoco.simulation.loop import simulate
from accfb_mujoco.simulation.montecarlo import run_monte_carlo
from accfb_mujoco.simulation.plant import load_plant
from accfb_mujoco.simulation.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]  # every page that may hold a table
MARK = re.compile(r"(<!-- table: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


def _figures(sc: Scenario):
    return error_figures(simulate(load_plant(), sc))


def table_figures() -> str:
    """The figures of bare accfb-sim: one column per recording."""
    return markdown_table({label: _figures(sc) for label, sc in FIGURES.items()})


def table_integral_vs_paper() -> str:
    paper, integral = (_figures(FIGURES[k]) for k in ("fig3_snr25", "fig3_integral_snr25"))
    rows = [
        ("x − x̂ (m)", "rms_x_err"),
        ("ẋ − v̂ (m/s)", "rms_xdot_err"),
        ("∫x − ∫x̂ (m·s)", "rms_x_int_err"),
        ("x̂(0) − x(0) (m)", "rms_x0_err"),
        ("v̂(0) − ẋ(0) (m/s)", "rms_xdot0_err"),
    ]
    lines = ["| RMS, 0.5–2 s | paper's set | integral set | ratio |", "|---|---:|---:|---:|"]
    for label, key in rows:
        p, i = getattr(paper, key), getattr(integral, key)
        lines.append(f"| {label} | {p:.2e} | {i:.2e} | {p / i:.0f}× |")
    return "\n".join(lines)


def table_conditioning() -> str:
    p = load_plant().params
    times = (0.05, 0.1, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0)
    lines = ["| window time t (s) | " + " | ".join(f"{t:g}" for t in times) + " |", "|---|" + "---:|" * len(times)]
    for name, eq in EQUATION_SETS.items():
        cond = condition_numbers(eq, np.array(times), p.a, p.b)
        lines.append(f"| {name} | " + " | ".join(f"{c:.1e}" for c in cond) + " |")
    return "\n".join(lines)


def table_bias() -> str:
    cases = {
        "integral-bias, exact-zoh": Scenario(equations="integral-bias", accel_bias=0.2),
        "integral-bias, trapezoid": Scenario(equations="integral-bias", quadrature="trapezoid", accel_bias=0.2),
        "integral (no β)": Scenario(equations="integral", accel_bias=0.2),
        "paper's set": Scenario(equations="paper", accel_bias=0.2),
    }
    figs = {name: _figures(sc) for name, sc in cases.items()}
    rows = [
        ("max abs(x − x̂), t ≥ 0.5 s (m)", "max_x_err_settled", "{:.1e}"),
        ("max abs(β̂ − β), t ≥ 0.5 s (m/s²)", "max_bias_err_settled", "{:.1e}"),
        ("abs(x − x̂) < 1 mm from t = (s)", "settle_time", "{:.3f}"),
    ]
    lines = ["| β = 0.2 m/s², noise-free | " + " | ".join(figs) + " |", "|---|" + "---:|" * len(figs)]
    for label, key, fmt in rows:
        cells = []
        for f in figs.values():
            v = getattr(f, key)
            cells.append("—" if np.isnan(v) else "never" if np.isinf(v) else fmt.format(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_long_runs() -> str:
    long = dict(duration=60.0, reference="periodic", t_max=1.0)
    lines = ["| 60 s, t_max = 1 s | paper's set | integral set |", "|---|---:|---:|"]
    cells = {k: [] for k in range(5)}
    for equations in ("paper", "integral"):
        clean = simulate(load_plant(), Scenario(equations=equations, **long))
        noisy = simulate(load_plant(), Scenario(equations=equations, noise_snr_db=25.0, **long))
        ok = clean.est_valid
        ex, ev = np.abs(clean.x - clean.est_x)[ok], np.abs(clean.xdot - clean.est_xdot)[ok]
        t = clean.t[ok]
        cells[0].append(f"{ex.max():.1e}, {ev.max():.1e}")
        cells[1].append(f"{ex[t < 10].max():.1e} / {ex[t >= 50].max():.1e}")
        e, tn = (noisy.x - noisy.est_x)[noisy.est_valid], noisy.t[noisy.est_valid]
        early, late = (np.sqrt(np.mean(e[sel] ** 2)) for sel in ((tn >= 2) & (tn < 12), tn >= 50))
        cells[2].append(f"{early:.2e} / {late:.2e}")
        start = noisy.est_window_start[noisy.est_valid]
        switches = np.flatnonzero(np.diff(start) != 0) + 1
        step = np.abs(np.diff(e))
        cells[3].append(f"{step[switches - 1].max():.1e} / {np.percentile(step, 99.9):.1e}")
        cells[4].append(f"{abs(noisy.x_int[-1] - noisy.est_x_int[-1]):.1e}")
    labels = [
        "noise-free: max abs(x − x̂) (m), max abs(ẋ − v̂) (m/s)",
        "noise-free: worst abs(x − x̂), first 10 s / last 10 s (m)",
        "25 dB: RMS x − x̂ over 2–12 s / last 10 s (m)",
        "25 dB: largest hand-over step / 99.9th percentile of all steps of x − x̂ (m)",
        "25 dB: abs(∫x − ∫x̂) at 60 s (m·s)",
    ]
    lines += [f"| {label} | {cells[i][0]} | {cells[i][1]} |" for i, label in enumerate(labels)]
    return "\n".join(lines)


def table_monte_carlo() -> str:
    results = {eq: run_monte_carlo(Scenario(equations=eq, noise_snr_db=25.0), 1000)[0] for eq in EQUATION_SETS}
    from accfb_mujoco.numerics.statistics import SIGNALS

    names = {"paper": "paper's set", "integral": "integral set", "integral-bias": "integral-bias set"}
    lines = ["| RMS over 0.5–2 s | " + " | ".join(names[e] for e in results) + " |", "|---|" + "---:|" * len(results)]
    for signal, (label, unit) in SIGNALS.items():
        cells = [f"{np.median(r.rms[signal]):.2e} / {np.percentile(r.rms[signal], 95):.2e}" for r in results.values()]
        lines.append(f"| {label} ({unit}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_compare() -> str:
    return metrics_table(closed_loop_each=False)


def table_compare_each() -> str:
    return metrics_table(closed_loop_each=True)


TABLES = {
    "figures": table_figures,
    "integral-vs-paper": table_integral_vs_paper,
    "conditioning": table_conditioning,
    "bias": table_bias,
    "long-runs": table_long_runs,
    "monte-carlo": table_monte_carlo,
    "compare": table_compare,
    "compare-each": table_compare_each,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if a table differs")
    parser.add_argument("--only", nargs="+", choices=sorted(TABLES), help="recompute only these tables")
    args = parser.parse_args()
    texts = {page: page.read_text(encoding="utf-8") for page in PAGES}
    where: dict[str, list[str]] = {}  # table -> the pages holding it
    bodies: dict[str, str] = {}  # table -> what its page holds between the markers
    for page, text in texts.items():
        for m in MARK.finditer(text):
            where.setdefault(m.group("name"), []).append(page.relative_to(ROOT).as_posix())
            bodies[m.group("name")] = m.group("body")
    unknown = sorted(set(where) - set(TABLES))
    if unknown:
        print(f"the pages have tables this script does not know: {unknown} (in {where})", file=sys.stderr)
        return 2
    twice = {name: pages for name, pages in where.items() if len(pages) > 1}
    if twice:
        print(f"a table sits in one place only, these are in several: {twice}", file=sys.stderr)
        return 2
    wanted = [n for n in TABLES if n in where and (args.only is None or n in args.only)]
    fresh = {}
    for name in wanted:
        print(f"computing {name} ({where[name][0]}) ...", file=sys.stderr)
        fresh[name] = TABLES[name]().strip() + "\n"

    def swap(m: re.Match) -> str:
        name = m.group("name")
        return m.group(1) + fresh.get(name, m.group("body")) + m.group(4)

    if args.check:
        stale = [n for n in wanted if bodies[n] != fresh[n]]
        for n in stale:
            print(f"table {n} ({where[n][0]}) differs from the code's", file=sys.stderr)
        return 1 if stale else 0
    rewritten = 0
    for page, text in texts.items():
        new = MARK.sub(swap, text)
        if new != text:
            page.write_text(new, encoding="utf-8")
            rewritten += 1
    print(f"recomputed {len(fresh)} tables; rewrote {rewritten} pages", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
