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
- ``two_threads``: one run, two torch threads, the evaluation in place;
- stacked seeds (``recipes/stacked.py``, issue #43): ``stack_2_side_by_side``,
  two stacks of 2 seeds at once; ``stack_5_beside_a_run``, a stack of 5 seeds
  on one core beside a single run on the other (what a sweep lane with
  ``--stack 5`` does beside the other lane); ``stack_5_two_threads``, one stack
  of 5 on two threads; ``stack_10``, one stack of 10, which the recipe's
  memory check may refuse (then recorded with its message).

A stacked seed's cost is its stack's seconds per cycle over its seeds, against
the single runs of ``side_by_side`` (``stacked_seed_cost``, which
``recipes/sweep.py`` prices stacks with).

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
    "stack_2_side_by_side": [["seeds=[0,1]"], ["seeds=[2,3]"]],
    "stack_5_beside_a_run": [["seeds=[0,1,2,3,4]"], ["seed=5", "background_eval=false"]],
    "stack_5_two_threads": [["seeds=[0,1,2,3,4]", "threads=2"]],
    "stack_10": [["seeds=[0,1,2,3,4,5,6,7,8,9]"]],
}


def seeds_of(overrides: list[str]) -> int:
    """How many seeds a run of the layout trains."""
    for override in overrides:
        if override.startswith("seeds="):
            return len(override.removeprefix("seeds=").strip("[]").split(","))
    return 1


def run_layout(runs: list[list[str]], cycles: int, tmp: Path, task: str) -> list[float]:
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
            f"task={task}",
            *overrides,
            f"out={out}",
        ]
        out.parent.mkdir(parents=True, exist_ok=True)
        errors = open(out.parent / f"{out.name}.stderr", "w")
        processes.append(subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=errors))
        outs.append(out)
    for process in processes:
        if process.wait() != 0:
            stderr = Path(process.args[-1].removeprefix("out=") + ".stderr")
            reason = stderr.read_text().strip().splitlines()[-1:]
            raise RuntimeError(f"{' '.join(process.args[2:])}: {' '.join(reason)}")
    medians = []
    for out in outs:
        # A stack's seeds log the stack's cycle times: its first seed's folder has them.
        seed_dirs = sorted(path for path in out.glob("s[0-9]*") if path.is_dir())
        out = seed_dirs[0] if seed_dirs else out
        with open(out / "progress.csv", newline="") as f:
            seconds = [float(row["cycle_time_s"]) for row in csv.DictReader(f)][1:]
        medians.append(statistics.median(seconds))
    return medians


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=6)
    parser.add_argument("--task", default="FetchPush", help="a paper task (FetchPush, a Hand task)")
    parser.add_argument("--layouts", nargs="+", default=list(LAYOUTS), choices=list(LAYOUTS))
    args = parser.parse_args()
    results, refused = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.layouts:
            runs = LAYOUTS[name]
            try:
                per_cycle = run_layout(runs, args.cycles, Path(tmp) / name, args.task)
            except RuntimeError as error:
                refused[name] = str(error)
                print(f"{name:22s} did not run: {error}", flush=True)
                continue
            seeds = [seeds_of(run) for run in runs]
            # Seed-cycles per hour: a stack's cycle is a cycle of each of its seeds.
            cycles_per_hour = sum(n * 3600 / s for n, s in zip(seeds, per_cycle, strict=True))
            results[name] = {
                "runs_at_once": sum(seeds),
                "seeds_per_process": seeds,
                "seconds_per_cycle": [round(s, 2) for s in per_cycle],
                "machine_cycles_per_hour": round(cycles_per_hour, 1),
                "runs_of_2000_episodes_per_hour": round(cycles_per_hour / CYCLES_PER_RUN, 2),
            }
            print(
                f"{name:22s} {sum(seeds)} run(s), s per cycle "
                f"{', '.join(f'{s:.1f}' for s in per_cycle)}: {cycles_per_hour:.0f} cycles per "
                f"hour, {cycles_per_hour / CYCLES_PER_RUN:.2f} runs of 2,000 episodes per hour",
                flush=True,
            )
    if not results:
        print("no layout ran: nothing merged into benchmarks/results.json")
        return
    best = max(results, key=lambda name: results[name]["machine_cycles_per_hour"])
    print(f"most runs per hour: {best}")
    figures = {"cycles": args.cycles, "task": args.task, "layouts": results, "best": best}
    if "side_by_side" in results:
        single = statistics.mean(results["side_by_side"]["seconds_per_cycle"])
        costs = {}
        for name, figure in results.items():
            # One thread per process, as a sweep runs them: the price of a stack in a lane.
            for run, seconds in zip(LAYOUTS[name], figure["seconds_per_cycle"], strict=True):
                if seeds_of(run) > 1 and "threads=2" not in run:
                    costs.setdefault(str(seeds_of(run)), []).append(
                        seconds / seeds_of(run) / single
                    )
        figures["stacked_seed_cost"] = {k: round(max(v), 3) for k, v in costs.items()}
        print(f"a stacked seed's cycle over a single run's: {figures['stacked_seed_cost']}")
    figures["refused"] = refused
    key = "runs_per_hour" if args.task == "FetchPush" else f"runs_per_hour_{args.task}"
    merge_results({key: figures})


if __name__ == "__main__":
    main()
