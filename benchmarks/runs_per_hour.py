"""Runs per hour on the two cores: two runs side by side, one run with its evaluation in a worker, one run on two threads.

The recipe itself (its defaults: HGG+EBP, FetchPush-interval, K = 50,
``schedule=episode``, checkpoints every 5 cycles) with ``warmup_steps=0`` so
every cycle trains, for ``--cycles`` cycles, in fresh processes, one layout
after the other:

- ``side_by_side``: two runs (seeds 0 and 1) at once, one thread each, the
  evaluation in place (``background_eval=false``): what ``recipes/sweep.py``
  does on this machine;
- ``background_eval``: one run, one thread, its evaluation in a worker process
  on the other core (``background_eval=true``);
- ``two_threads``: one run, two torch threads, the evaluation in place.

Each run's median seconds per cycle leave its first cycle out. The machine's
throughput is runs-in-parallel / seconds per cycle; "runs per hour" are runs
of 2,000 episodes (40 cycles). It needs both cores free.

Prints the figures and merges them under "runs_per_hour" into
benchmarks/results.json.

Run: .venv/bin/python benchmarks/runs_per_hour.py [--cycles 6]
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from results_file import merge_results

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "hgg.py"
CYCLES_PER_RUN = 40  # 2,000 episodes of FetchPush

LAYOUTS = {
    "side_by_side": [["seed=0", "background_eval=false"], ["seed=1", "background_eval=false"]],
    "background_eval": [["seed=0", "background_eval=true"]],
    "two_threads": [["seed=0", "background_eval=false", "threads=2"]],
}


def run_layout(runs: list[list[str]], cycles: int, tmp: Path) -> list[float]:
    """Starts the runs together; returns each one's median seconds per cycle."""
    processes, outs = [], []
    for index, overrides in enumerate(runs):
        out = tmp / f"run{index}"
        command = [
            sys.executable,
            str(RECIPE),
            "epochs=1",
            f"cycles={cycles}",
            "warmup_steps=0",
            "plots=false",
            "progress_bar=false",
            *overrides,
            f"out={out}",
        ]
        processes.append(subprocess.Popen(command, stdout=subprocess.DEVNULL))
        outs.append(out)
    for process in processes:
        if process.wait() != 0:
            raise RuntimeError(f"a run failed: {process.args}")
    medians = []
    for out in outs:
        with open(out / "progress.csv", newline="") as f:
            seconds = [float(row["cycle_time_s"]) for row in csv.DictReader(f)][1:]
        medians.append(statistics.median(seconds))
    return medians


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=6)
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, runs in LAYOUTS.items():
            per_cycle = run_layout(runs, args.cycles, Path(tmp) / name)
            cycles_per_hour = sum(3600 / seconds for seconds in per_cycle)
            results[name] = {
                "runs_at_once": len(runs),
                "seconds_per_cycle": [round(s, 2) for s in per_cycle],
                "machine_cycles_per_hour": round(cycles_per_hour, 1),
                "runs_of_2000_episodes_per_hour": round(cycles_per_hour / CYCLES_PER_RUN, 2),
            }
            print(
                f"{name:16s} {len(runs)} run(s), s per cycle "
                f"{', '.join(f'{s:.1f}' for s in per_cycle)}: {cycles_per_hour:.0f} cycles per "
                f"hour, {cycles_per_hour / CYCLES_PER_RUN:.2f} runs of 2,000 episodes per hour",
                flush=True,
            )
    best = max(results, key=lambda name: results[name]["machine_cycles_per_hour"])
    print(f"most runs per hour: {best}")
    merge_results({"runs_per_hour": {"cycles": args.cycles, "layouts": results, "best": best}})


if __name__ == "__main__":
    main()
