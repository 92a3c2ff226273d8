"""Learning check of the DDPG + HER backbone on the simulator's own tasks.

Runs the recipe (``method=her``) on FetchReach-standard and FetchPush-standard
and reports the first episode count at which test success (100 deterministic
episodes on the target distribution) reached 0.5 and 0.9, and the best success.
Progress CSVs go to ``results/her_learning/<task>/``; figures to
``benchmarks/results.json`` under ``"her_learning"``.

    python benchmarks/her_learning.py                      # both tasks
    python benchmarks/her_learning.py --tasks FetchReach --cycles 6
    python benchmarks/her_learning.py --tasks FetchPush --cycles 80 --resume   # extend a run
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir
from results_file import load_results, merge_results

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes import hgg  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_CYCLES = {"FetchReach": 6, "FetchPush": 30}


def first_episode_reaching(rows, level):
    for row in rows:
        if float(row["test_success"]) >= level:
            return int(row["episode"])
    return None


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--tasks", nargs="+", default=list(DEFAULT_CYCLES), choices=list(DEFAULT_CYCLES)
    )
    parser.add_argument(
        "--cycles", type=int, default=None, help="cycles of 50 episodes (default per task)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--normalizer-data",
        choices=["sampled", "rollout"],
        default="sampled",
        help="the recipe's normalizer_data (the committed figures used rollout)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue each task's run from its checkpoint"
    )
    args = parser.parse_args(argv)
    os.chdir(ROOT)  # the recipe's paths and the recorded command are relative to the repository

    section = load_results().get("her_learning", {})
    for task in args.tasks:
        cycles = args.cycles or DEFAULT_CYCLES[task]
        out = Path("results") / "her_learning" / task
        overrides = [
            f"task={task}",
            "distribution=standard",
            "method=her",
            "prioritization=none",
            "epochs=1",
            f"cycles={cycles}",
            f"seed={args.seed}",
            f"threads={args.threads}",
            f"normalizer_data={args.normalizer_data}",
            f"out={out}",
            "progress_bar=false",
        ]
        if args.resume:
            overrides.append("resume=true")
        with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
            cfg = compose(config_name="hgg", overrides=overrides)
        hgg.train(cfg)
        with open(out / "progress.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        figures = {
            "command": f"python recipes/hgg.py {' '.join(overrides)}",
            "episodes": int(rows[-1]["episode"]),
            "first_episode_success_0.5": first_episode_reaching(rows, 0.5),
            "first_episode_success_0.9": first_episode_reaching(rows, 0.9),
            "best_success": max(float(r["test_success"]) for r in rows),
            "final_success": float(rows[-1]["test_success"]),
            "seconds_per_cycle_median": sorted(float(r["cycle_time_s"]) for r in rows)[
                len(rows) // 2
            ],
        }
        section[f"{task}-standard"] = figures
        print(task, json.dumps(figures, indent=1))
        merge_results({"her_learning": section})


if __name__ == "__main__":
    main()
