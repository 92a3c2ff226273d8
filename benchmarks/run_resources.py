"""What one run of the recipe needs, per task: cores, peak memory, wall-clock per 1,000 episodes.

For each task (its ``interval`` distribution, the recipe's defaults otherwise:
HGG+EBP, or HGG where EBP is not defined), runs ``recipes/hgg.py`` for
``--cycles`` cycles of 50 episodes in a fresh process with one thread, the
evaluation in place (``background_eval=false``, one core: how the sweep runs
two side by side) and ``warmup_steps=0`` (so every cycle trains, as all but
the first few cycles of a real run do). Reports the median cycle time from
its ``progress.csv``, the process's peak resident memory and what the recipe's
up-front estimate (``memory_estimate``) said.

Prints a table and merges it under "run_resources" into
benchmarks/results.json; ``recipes/sweep.py --dry-run`` reads the seconds per
cycle from there.

Run: .venv/bin/python benchmarks/run_resources.py [--cycles 2] [--tasks FetchPush ...]
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from results_file import merge_results

from torchrl_hgg import TASKS
from torchrl_hgg.envs.tasks import task_spec

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes.factories import memory_estimate  # noqa: E402
from recipes.hgg import Config  # noqa: E402

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "hgg.py"


def prioritization(task: str) -> str:
    return "none" if task_spec(task, "interval").energy_clip is None else "energy"


def measure(task: str, cycles: int) -> dict:
    overrides = [
        f"task={task}",
        f"prioritization={prioritization(task)}",
        "epochs=1",
        f"cycles={cycles}",
        "warmup_steps=0",
        "background_eval=false",
        "plots=false",
        "progress_bar=false",
        "threads=1",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        with open(Path(tmp) / "stderr.txt", "w+") as stderr:
            process = subprocess.Popen(
                [sys.executable, str(RECIPE), *overrides, f"out={out}"],
                stdout=subprocess.DEVNULL,
                stderr=stderr,
            )
            # wait4 gives this child's own peak resident memory.
            _, status, usage = os.wait4(process.pid, 0)
            process.returncode = os.waitstatus_to_exitcode(status)
            if process.returncode != 0:
                stderr.seek(0)
                raise RuntimeError(f"{task} failed ({process.returncode}): {stderr.read()[-2000:]}")
        with open(out / "progress.csv") as f:
            seconds = [float(row["cycle_time_s"]) for row in csv.DictReader(f)]
    cfg = Config(**dict(o.split("=", 1) for o in overrides[:2]))
    cfg.rollout_batch = cfg.episodes
    estimate_mb, _ = memory_estimate(cfg)
    per_cycle = statistics.median(seconds)
    return {
        "horizon": task_spec(task, "interval").horizon,
        "seconds_per_cycle": round(per_cycle, 2),
        "minutes_per_1000_episodes": round(per_cycle * 1000 / cfg.episodes / 60, 1),
        "peak_rss_mb": round(usage.ru_maxrss / 1024),
        "estimate_mb": round(estimate_mb),
        "cores": 1,
        "prioritization": prioritization(task),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    args = parser.parse_args()
    results = {}
    for task in args.tasks:
        results[task] = row = measure(task, args.cycles)
        print(
            f"{task:28s} T={row['horizon']:3d}  {row['seconds_per_cycle']:6.1f} s/cycle  "
            f"{row['minutes_per_1000_episodes']:5.1f} min/1,000 episodes  peak "
            f"{row['peak_rss_mb']} MB (estimate {row['estimate_mb']} MB)",
            flush=True,
        )
    merge_results({"run_resources": {"cycles": args.cycles, "tasks": results}})


if __name__ == "__main__":
    main()
