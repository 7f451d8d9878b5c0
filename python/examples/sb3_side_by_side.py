"""Stable-Baselines3 SAC and MPC_SAC beside mpcnav's on static: runs what is missing, then
writes the comparison report.

Cells: `static-mpc_sac` (eps_0 = 0.25) and `static-sac` (eps_0 = 0), seeds 1-3, 100k env steps,
evaluation every 10k (the budget of mpcnav's experiments/table2.toml cells of the same names).
Resumable: a seed whose directory holds result.json is done; an unfinished one is run again.

    python python/examples/sb3_side_by_side.py [--parallel 1] [--report]

Results: experiments/results/sb3/<cell>/seed-<s>/ (see sb3_sac.py) and
experiments/results/sb3/report.md, beside mpcnav's experiments/results/table2/.
"""

import argparse
import csv
import json
import math
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[2]
OUT = REPO / "experiments" / "results" / "sb3"
MPCNAV = REPO / "experiments" / "results" / "table2"
CELLS = {"static-mpc_sac": 0.25, "static-sac": 0.0}
SEEDS = [1, 2, 3]
ENV_STEPS, EVAL_EVERY = 100_000, 10_000


def run_missing(parallel):
    todo = [(c, s) for s in SEEDS for c in CELLS if not (OUT / c / f"seed-{s}" / "result.json").exists()]
    print(f"sb3 side by side: {len(CELLS) * len(SEEDS)} runs, {len(todo)} to run", flush=True)
    running = []
    for cell, seed in todo:
        out = OUT / cell / f"seed-{seed}"
        cmd = [sys.executable, str(REPO / "python" / "examples" / "sb3_sac.py"), "--world", "static",
               "--eps0", str(CELLS[cell]), "--seed", str(seed), "--env-steps", str(ENV_STEPS),
               "--eval-every", str(EVAL_EVERY), "--out", str(out)]
        out.mkdir(parents=True, exist_ok=True)
        log = open(out / "run.log", "w")
        running.append((cell, seed, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)))
        print(f"{cell} seed {seed}: started", flush=True)
        while len(running) >= parallel:
            running = wait_one(running)
    while running:
        running = wait_one(running)


def wait_one(running):
    cell, seed, proc = running[0]
    rc = proc.wait()
    print(f"{cell} seed {seed}: {'finished' if rc == 0 else f'failed ({rc})'}", flush=True)
    return running[1:]


def read_evals(path):
    with open(path) as f:
        return [{k: float(v) if k != "world" else v for k, v in row.items()} for row in csv.DictReader(f)]


def mean_se(xs):
    if not xs:
        return float("nan"), float("nan")
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return m, float("nan")
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs))


def fmt(m, se):
    return f"{100 * m:.1f} ± {100 * se:.1f}" if not math.isnan(se) else f"{100 * m:.1f}"


def runs_of(root, cell):
    runs = {}
    for s in SEEDS:
        d = root / cell / f"seed-{s}"
        if (d / "result.json").exists():
            runs[s] = (json.loads((d / "result.json").read_text()), read_evals(d / "evals.csv"))
    return runs


def report():
    lines = ["# Stable-Baselines3 SAC beside mpcnav on static", "",
             "Written by `python python/examples/sb3_side_by_side.py --report` from the runs below and",
             "mpcnav's `experiments/results/table2/` (same cells, seeds 1-3, same budget and protocol).",
             "Rates: the 70-goal evaluation (percent, mean ± standard error over the seeds done).", ""]
    lines += ["| cell | implementation | seeds | success % | collision % | timeout % | wall s / run | env steps/s |",
              "|---|---|---|---|---|---|---|---|"]
    curves = {}
    for cell in CELLS:
        for impl, root in (("SB3 2.9.2", OUT), ("mpcnav", MPCNAV)):
            runs = runs_of(root, cell)
            if not runs:
                lines.append(f"| {cell} | {impl} | 0 | | | | | |")
                continue
            finals = [r for r, _ in runs.values()]
            if impl == "mpcnav":
                rates = [r["final_eval"][0] for r in finals]
                succ = [x["success"] for x in rates]
                coll = [x["collision"] for x in rates]
                tout = [x["timeout"] for x in rates]
            else:
                succ = [r["success"] for r in finals]
                coll = [r["collision"] for r in finals]
                tout = [r["timeout"] for r in finals]
            wall = [r["wall_s"] for r in finals]
            sps = [r["env_steps"] / r["wall_s"] for r in finals]
            lines.append(
                f"| {cell} | {impl} | {','.join(map(str, runs))} | {fmt(*mean_se(succ))} | "
                f"{fmt(*mean_se(coll))} | {fmt(*mean_se(tout))} | {sum(wall) / len(wall):.0f} | "
                f"{sum(sps) / len(sps):.0f} |")
            curves[(cell, impl)] = [e for _, e in runs.values()]
    lines += ["", "## Success along training (percent, mean over the seeds done)", ""]
    marks = list(range(EVAL_EVERY, ENV_STEPS + 1, EVAL_EVERY))
    lines += ["| cell | implementation | " + " | ".join(f"{m // 1000}k" for m in marks) + " |",
              "|---|---|" + "---|" * len(marks)]
    for (cell, impl), per_seed in curves.items():
        cols = []
        for m in marks:
            # Each run's evaluation nearest this mark (mpcnav's land within a few steps of it).
            nearest = [min(evals, key=lambda e: abs(e["env_steps"] - m)) for evals in per_seed if evals]
            vals = [e["success"] for e in nearest if abs(e["env_steps"] - m) < EVAL_EVERY / 2]
            cols.append(f"{100 * sum(vals) / len(vals):.1f}" if vals else "")
        lines.append(f"| {cell} | {impl} | " + " | ".join(cols) + " |")
    lines += ["", "mpcnav's columns are its periodic evaluations (evals.csv); its final evaluation "
              "(result.json, the table above) is taken once more at the run's end and may differ "
              "from the 100k column by a few points.", ""]
    lines += ["## Final success by seed (percent)", "",
              "| cell | implementation | " + " | ".join(f"seed {s}" for s in SEEDS) + " |",
              "|---|---|" + "---|" * len(SEEDS)]
    for cell in CELLS:
        for impl, root in (("SB3 2.9.2", OUT), ("mpcnav", MPCNAV)):
            runs = runs_of(root, cell)
            cols = []
            for s in SEEDS:
                if s not in runs:
                    cols.append("")
                    continue
                r = runs[s][0]
                cols.append(f"{100 * (r['final_eval'][0]['success'] if impl == 'mpcnav' else r['success']):.1f}")
            lines.append(f"| {cell} | {impl} | " + " | ".join(cols) + " |")
    lines += ["", "Provenance: each run's result.json (command, commit, machine, versions, wall time)."]
    (OUT / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parallel", type=int, default=1, help="runs at the same time (each uses one core)")
    ap.add_argument("--report", action="store_true", help="only write the report")
    args = ap.parse_args()
    if args.parallel < 1:
        sys.exit(f"--parallel must be >= 1, got {args.parallel}")
    if not args.report:
        run_missing(args.parallel)
    OUT.mkdir(parents=True, exist_ok=True)
    report()


if __name__ == "__main__":
    main()
