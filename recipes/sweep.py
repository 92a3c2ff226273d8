"""Run the recipe for several methods and seeds, a few processes at a time, then plot.

    python recipes/sweep.py --root results/fetchpush_interval \
        --methods hgg+ebp hgg her+ebp her --seeds 0 1 2 3 4 -- epochs=1 cycles=40

Each run goes to ``ROOT/<method>-s<seed>`` with one thread. A run whose
``progress.csv`` already has every cycle is skipped and one with a checkpoint is
resumed, so the same command continues an interrupted sweep. When the runs
fill the cores (2 x --parallel > cores) they evaluate in place
(``background_eval=false``) unless told otherwise. At the end
``ROOT/success.png`` compares the methods (median and 20-80% band over seeds).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from pathlib import Path

from recipes.plot import plot_curves

RECIPE = Path(__file__).resolve().parent / "hgg.py"
METHODS = {
    "hgg+ebp": ["method=hgg", "prioritization=energy"],
    "hgg": ["method=hgg", "prioritization=none"],
    "her+ebp": ["method=her", "prioritization=energy"],
    "her": ["method=her", "prioritization=none"],
}


def expected_cycles(overrides: list[str]) -> int:
    values = dict(o.split("=", 1) for o in overrides if "=" in o)
    return int(values.get("epochs", 20)) * int(values.get("cycles", 20))


def finished_cycles(run_dir: Path) -> int:
    path = run_dir / "progress.csv"
    if not path.exists():
        return 0
    with open(path, newline="") as f:
        return sum(1 for _ in csv.DictReader(f))


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("overrides", nargs="*", help="recipe overrides, e.g. epochs=1 cycles=40")
    args = parser.parse_args(argv)
    if args.parallel < 1:
        parser.error(f"--parallel must be >= 1, got {args.parallel}")
    total = expected_cycles(args.overrides)
    # Runs sharing the cores gain nothing from a background evaluation worker.
    shared = args.parallel * 2 > (os.cpu_count() or 1)
    if shared and not any(o.startswith("background_eval=") for o in args.overrides):
        args.overrides.append("background_eval=false")

    queue = []
    for seed in args.seeds:
        for method in args.methods:
            run_dir = args.root / f"{method}-s{seed}"
            if finished_cycles(run_dir) >= total:
                print(f"done already: {run_dir}")
                continue
            resume = ["resume=true"] if (run_dir / "checkpoint.pt").exists() else []
            command = [
                sys.executable,
                str(RECIPE),
                *METHODS[method],
                f"seed={seed}",
                f"out={run_dir}",
                "threads=1",
                "progress_bar=false",
                *resume,
                *args.overrides,
            ]
            queue.append((run_dir, command))

    running = []
    failed = []
    while queue or running:
        while queue and len(running) < args.parallel:
            run_dir, command = queue.pop(0)
            run_dir.mkdir(parents=True, exist_ok=True)
            log = open(run_dir / "train.log", "a")
            print(f"start: {run_dir}", flush=True)
            running.append(
                (run_dir, subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT), log)
            )
        time.sleep(5)
        for entry in list(running):
            run_dir, process, log = entry
            if process.poll() is not None:
                log.close()
                running.remove(entry)
                status = "finished" if process.returncode == 0 else f"FAILED ({process.returncode})"
                if process.returncode != 0:
                    failed.append(run_dir)
                print(f"{status}: {run_dir}", flush=True)

    runs = sorted(p for p in args.root.iterdir() if (p / "progress.csv").exists())
    if runs:
        plot_curves(runs, args.root / "success.png", title=args.root.name)
        print(f"wrote {args.root / 'success.png'}")
    if failed:
        sys.exit(f"failed runs: {', '.join(map(str, failed))}")


if __name__ == "__main__":
    main()
