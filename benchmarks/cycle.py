"""One training cycle of the recipe, phase by phase: both schedules, HGG+EBP and HER, both update paths.

Builds envs, agent, buffer and (HGG) goal proposal with the recipe's own
factories on FetchPush-interval, K = 50 episodes per cycle, 100 evaluation
episodes, and runs ``--cycles`` cycles of the library's
:class:`~torchrl_hgg.cycle.TrainingCycle` (the cycle the recipe runs), timed
from the inside by its phase timers:

- ``rollout``: the K exploration episodes without the proposer,
- ``proposer``: HGG's goal proposal, which runs inside the envs' reset,
- ``store``: buffer extend; ``normalizers``: the normaliser batches,
- ``sample``: the 1,000 HER minibatches; ``updates``: the 1,000 DDPG updates
  and 50 target updates,
- ``evaluation``: the 100 test episodes, run after the cycle as the recipe
  does in place (the transform's pool feed is part of ``rollout``).

Configurations: ``schedule=cycle`` (the K episodes rolled out together, then
the updates) and ``schedule=episode`` (the authors': one reset of all K, then
each episode followed by its updates), each for HGG+EBP and HER, with the
recipe's default update path (``fused``), and HGG+EBP with the
``loss_module`` path (``schedule=cycle``).
The configurations run in turn for each cycle index, so that a load that
changes during the run affects all of them alike.

No warm-up (updates from the first cycle). The HGG pool is first filled to
its 1,000 trajectories (random-action episodes whose achieved goals are
drifted past the movement threshold): the proposer then costs what it costs
in every cycle after the first ~20 of a run. Each configuration gets a fresh
agent with the same seed. Figures are medians over the cycles.

Prints the figures and merges them under "cycle" into benchmarks/results.json.

Run: .venv/bin/python benchmarks/cycle.py [--cycles 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch
from results_file import merge_results

from torchrl_hgg import evaluate

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes.factories import (  # noqa: E402
    make_agent,
    make_buffer,
    make_envs,
    make_goal_proposal,
    make_training_cycle,
    seed_everything,
)
from recipes.hgg import Config  # noqa: E402

CONFIGS = {
    "hgg+ebp cycle": dict(method="hgg", prioritization="energy", schedule="cycle"),
    "hgg+ebp episode": dict(method="hgg", prioritization="energy", schedule="episode"),
    "her cycle": dict(method="her", prioritization="none", schedule="cycle"),
    "her episode": dict(method="her", prioritization="none", schedule="episode"),
    "hgg+ebp cycle loss_module": dict(
        method="hgg", prioritization="energy", schedule="cycle", update_implementation="loss_module"
    ),
}
PHASES = (
    "rollout",
    "proposer",
    "store",
    "normalizers",
    "sample",
    "updates",
    "evaluation",
    "total",
)


def fill_pool(pool, train_env, horizon: int) -> None:
    rollout = train_env.rollout(horizon, break_when_any_done=False)
    achieved = torch.cat([rollout["achieved_goal"], rollout["next", "achieved_goal"][:, -1:]], 1)
    drift = torch.linspace(0, 2 * pool.threshold, achieved.shape[1])[:, None]
    while len(pool) < pool.pool_size:
        pool.extend(achieved + drift, initial_observation=rollout["observation"][:, 0])


class Setup:
    """One configuration's envs, agent and cycle, with the proposer timed."""

    def __init__(self, options: dict):
        defaults = {"task": "FetchPush", "distribution": "interval", "seed": 0, "warmup_steps": 0}
        cfg = Config(**(defaults | options))
        cfg.rollout_batch = cfg.episodes
        seed_everything(cfg.seed)
        self.train_env, self.eval_env = make_envs(cfg)
        nets, loss_module, optimizer_step, exploration = make_agent(cfg, self.train_env)
        buffer, _ = make_buffer(cfg, sample_keys=loss_module.in_keys)  # as the recipe
        self.proposer_time = 0.0
        if cfg.method == "hgg":
            proposer = make_goal_proposal(cfg, nets, self.train_env, self.eval_env).proposer
            pool = proposer.pool
            with torch.no_grad():
                fill_pool(pool, self.train_env, 50)
            propose = proposer.propose

            def timed_propose(*args, **kwargs):
                start = time.perf_counter()
                goals = propose(*args, **kwargs)
                self.proposer_time += time.perf_counter() - start
                return goals

            proposer.propose = timed_propose
        self.actor = nets.actor
        self.cycle = make_training_cycle(
            cfg, self.train_env, nets, exploration, buffer, optimizer_step
        )

    def run(self) -> dict[str, float]:
        self.proposer_time = 0.0
        start = time.perf_counter()
        self.cycle.run()
        times = defaultdict(float, self.cycle.timings)
        times["rollout"] -= self.proposer_time
        times["proposer"] = self.proposer_time
        evaluation_start = time.perf_counter()
        evaluate(self.eval_env, self.actor, self.cycle.horizon)
        times["evaluation"] = time.perf_counter() - evaluation_start
        times["total"] = time.perf_counter() - start
        return {phase: times[phase] for phase in PHASES}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    setups = {name: Setup(options) for name, options in CONFIGS.items()}
    times = {name: defaultdict(list) for name in CONFIGS}
    for _ in range(args.cycles):
        for name, setup in setups.items():
            for phase, seconds in setup.run().items():
                times[name][phase].append(seconds)
    figures = {
        name: {phase: statistics.median(values) for phase, values in phases.items()}
        for name, phases in times.items()
    }
    print(f"One cycle (K=50, 1000 updates, 100 test episodes), median of {args.cycles} cycles, s:")
    print(f"  {'phase':12s}" + "".join(f"{name:>28s}" for name in figures))
    for phase in PHASES:
        print(f"  {phase:12s}" + "".join(f"{f[phase]:28.3f}" for f in figures.values()))
    ratios = {
        "hgg+ebp episode / cycle": figures["hgg+ebp episode"]["total"]
        / figures["hgg+ebp cycle"]["total"],
        "her episode / cycle": figures["her episode"]["total"] / figures["her cycle"]["total"],
        "rollout hgg+ebp episode / cycle": figures["hgg+ebp episode"]["rollout"]
        / figures["hgg+ebp cycle"]["rollout"],
        "updates loss_module / fused": figures["hgg+ebp cycle loss_module"]["updates"]
        / figures["hgg+ebp cycle"]["updates"],
        "cycle loss_module / fused": figures["hgg+ebp cycle loss_module"]["total"]
        / figures["hgg+ebp cycle"]["total"],
    }
    for name, ratio in ratios.items():
        print(f"  {name}: {ratio:.2f}x")
    merge_results(
        {
            "cycle": {
                "task": "FetchPush-interval",
                "episodes_per_cycle": 50,
                "eval_episodes": 100,
                "updates_per_cycle": 1000,
                "cycles": args.cycles,
                "pool_prefilled": 1000,
                "threads": 1,
                "seconds": {
                    name: {phase: round(value, 3) for phase, value in f.items()}
                    for name, f in figures.items()
                },
                "ratios": {name: round(ratio, 3) for name, ratio in ratios.items()},
            }
        }
    )


if __name__ == "__main__":
    main()
