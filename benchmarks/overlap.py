"""Two cores in one run: the cycle's evaluation overlapped with the next cycle's work.

A cycle of the recipe runs its 1,000 DDPG updates, then 100 deterministic test
episodes. The test episodes only read a snapshot of the actor, so the recipe's
``Evaluator(background=True)`` runs them in a worker process while the main
process goes on with the next cycle (``background_eval=true``).

Two figures, each a ratio of wall-clock seconds measured in this run:

- ``overlap``: 1,000 fused updates on a buffer of Fetch-sized synthetic
  episodes and one evaluation of 100 FetchPush-interval episodes by the
  background ``Evaluator``; ``sequential`` runs the updates, then the
  evaluation, ``overlapped`` submits the evaluation first. The two orders
  alternate; medians over ``--repeats``.
- ``overlap_recipe``: the recipe itself (HGG+EBP on FetchPush-interval, K = 50,
  no warm-up so every cycle trains) for ``--cycles`` cycles with
  ``background_eval=false`` and ``=true``; median seconds per cycle, the first
  cycle (start-up) left out.

It needs two free cores: with other runs on the machine there is nothing to
overlap onto. Prints the figures and merges them into benchmarks/results.json.

Run: .venv/bin/python benchmarks/overlap.py [--repeats 3] [--cycles 6]
"""

from __future__ import annotations

import argparse
import csv
import functools
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from her_sampler import fetch_sized_episodes
from hydra import compose, initialize_config_dir
from results_file import merge_results

from torchrl_hgg import Evaluator, make_env, make_reward_fn
from torchrl_hgg.loss import HERDDPGLoss
from torchrl_hgg.networks import make_actor_critic
from torchrl_hgg.optimizer_step import DDPGOptimizerStep
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes import hgg  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

OBS, GOAL, ACTION, HORIZON, EVAL_EPISODES = 25, 3, 4, 50, 100
UPDATES, UPDATES_PER_TARGET = 1000, 20


def measure_overlap(repeats: int) -> dict:
    nets = make_actor_critic(OBS, GOAL, ACTION)
    updater = DDPGOptimizerStep(
        HERDDPGLoss(nets.actor, nets.critic),
        obs_normalizer=nets.obs_normalizer,
        goal_normalizer=nets.goal_normalizer,
    )
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(make_reward_fn("FetchPush-v4")), capacity=1000, batch_size=256
    )
    buffer.extend(fetch_sized_episodes(1000, torch.Generator().manual_seed(0)))
    create_env = functools.partial(make_env, "FetchPush", "interval", num_envs=EVAL_EPISODES, seed=1)
    evaluator = Evaluator(
        create_env(), nets.actor, HORIZON, background=True, create_env_fn=create_env
    )

    def updates() -> float:
        start = time.perf_counter()
        for step in range(UPDATES):
            updater.update(buffer.sample())
            if step % UPDATES_PER_TARGET == UPDATES_PER_TARGET - 1:
                updater.update_target()
        return time.perf_counter() - start

    def evaluation() -> float:
        start = time.perf_counter()
        evaluator.submit()
        evaluator.result()
        return time.perf_counter() - start

    evaluation()  # the worker's first rollout pays its start-up
    walls = {"sequential": [], "overlapped": []}
    update_s = {order: [] for order in walls}
    for _ in range(repeats):
        for order in walls:
            start = time.perf_counter()
            if order == "sequential":
                update_s[order].append(updates())
                evaluation()
            else:
                evaluator.submit()
                update_s[order].append(updates())
                evaluator.result()
            walls[order].append(time.perf_counter() - start)
    evaluator.close()
    evaluation_s = statistics.median(
        walls["sequential"][i] - update_s["sequential"][i] for i in range(repeats)
    )
    med = {order: statistics.median(values) for order, values in walls.items()}
    return {
        "updates": UPDATES,
        "eval_episodes": EVAL_EPISODES,
        "repeats": repeats,
        "threads_per_process": 1,
        **{f"{order}_wall_s": round(value, 3) for order, value in med.items()},
        **{f"{order}_updates_s": round(statistics.median(v), 3) for order, v in update_s.items()},
        "sequential_evaluation_s": round(evaluation_s, 3),
        "sequential_over_overlapped": round(med["sequential"] / med["overlapped"], 3),
    }


def measure_recipe(cycles: int) -> dict:
    seconds = {}
    with tempfile.TemporaryDirectory() as tmp:
        for background in (False, True):
            overrides = [
                "epochs=1",
                f"cycles={cycles}",
                "warmup_steps=0",
                "threads=1",
                "progress_bar=false",
                "plots=false",
                f"background_eval={str(background).lower()}",
                f"out={tmp}/{background}",
            ]
            with initialize_config_dir(
                config_dir=str(ROOT / "recipes" / "config"), version_base=None
            ):
                hgg.train(compose(config_name="hgg", overrides=overrides))
            with open(Path(tmp) / str(background) / "progress.csv", newline="") as f:
                times = [float(row["cycle_time_s"]) for row in csv.DictReader(f)][1:]
            seconds["background" if background else "in_place"] = statistics.median(times)
    return {
        "command": "recipe defaults (HGG+EBP, FetchPush-interval, K=50) with warmup_steps=0 threads=1",
        "cycles": cycles,
        "in_place_cycle_s": round(seconds["in_place"], 3),
        "background_cycle_s": round(seconds["background"], 3),
        "in_place_over_background": round(seconds["in_place"] / seconds["background"], 3),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cycles", type=int, default=6)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    overlap = measure_overlap(args.repeats)
    print(f"{UPDATES} updates + {EVAL_EPISODES} test episodes, median of {args.repeats}, s:")
    for order in ("sequential", "overlapped"):
        print(
            f"  {order:10s} wall {overlap[f'{order}_wall_s']:6.2f}"
            f"   updates {overlap[f'{order}_updates_s']:6.2f}"
        )
    print(f"  sequential / overlapped: {overlap['sequential_over_overlapped']:.2f}x")
    recipe = measure_recipe(args.cycles)
    print(
        f"recipe, median s per cycle: in place {recipe['in_place_cycle_s']:.2f}, "
        f"background {recipe['background_cycle_s']:.2f}: {recipe['in_place_over_background']:.2f}x"
    )
    merge_results({"overlap": overlap, "overlap_recipe": recipe})


if __name__ == "__main__":
    main()
