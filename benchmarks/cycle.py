"""One training cycle of the recipe, phase by phase, HGG+EBP and HER, with both update implementations.

Builds envs, agent, buffer and (HGG) pool, proposer and transform with the
recipe's own factories (``recipes/factories.py``) on FetchPush-interval, K = 50
episodes per cycle, 100 evaluation episodes, and runs ``--cycles`` cycles of
the recipe's loop (``recipes/hgg.py``) with a timer around each phase:

- ``rollout``: the K exploration episodes (for HGG without the proposer),
- ``proposer``: HGG's goal proposal, which runs inside the rollout's reset,
- ``store``: buffer extend and normaliser update,
- ``sample``: the 1,000 HER minibatches of the cycle,
- ``updates``: the 1,000 DDPG updates and 50 target updates of the recipe's
  optimisation step (the fused implementation),
- ``updates_loss_module``: the same for a second agent with the same initial
  parameters and the loss-module implementation, fed the same minibatches
  (the two alternate which goes first); it is not part of ``total``,
- ``pool``: the HGG pool update,
- ``evaluation``: the 100 deterministic test episodes.

No warm-up (updates from the first cycle). The HGG pool is first filled to its
1,000 trajectories (random-action episodes, their achieved goals drifted so
that all pass the movement threshold): the proposer then costs what it costs
in every cycle after the first ~20 of a run. Each configuration gets a fresh
agent with the same seed. Figures are medians over the cycles;
``total_with_loss_module`` is the cycle with the loss-module updates instead.

Prints the figures and merges them under "cycle" into benchmarks/results.json.

Run: .venv/bin/python benchmarks/cycle.py [--cycles 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))

from evaluation import evaluate  # noqa: E402
from factories import (  # noqa: E402
    episode_length,
    make_agent,
    make_buffer,
    make_envs,
    make_goal_proposal,
    seed_everything,
)
from hgg import Config  # noqa: E402
from results_file import merge_results  # noqa: E402

from torchrl_hgg.optimizer_step import DDPGOptimizerStep  # noqa: E402

CONFIGS = {
    "hgg+ebp": dict(method="hgg", prioritization="energy"),
    "her": dict(method="her", prioritization="none"),
}
PHASES = ("rollout", "proposer", "store", "sample", "updates", "pool", "evaluation", "total")
EXTRA = ("updates_loss_module", "total_with_loss_module")


def fill_pool(pool, train_env, horizon: int) -> None:
    rollout = train_env.rollout(horizon, break_when_any_done=False)
    achieved = torch.cat([rollout["achieved_goal"], rollout["next", "achieved_goal"][:, -1:]], 1)
    drift = torch.linspace(0, 2 * pool.threshold, achieved.shape[1])[:, None]
    while len(pool) < pool.pool_size:
        pool.extend(achieved + drift, initial_observation=rollout["observation"][:, 0])


def run(options: dict, cycles: int) -> dict[str, float]:
    cfg = Config(task="FetchPush", distribution="interval", seed=0, warmup_steps=0, **options)
    torch.set_num_threads(1)
    train_env, eval_env = make_envs(cfg)
    horizon = episode_length(cfg)
    seed_everything(cfg.seed)
    nets, loss_module, updater, exploration = make_agent(cfg, train_env)
    seed_everything(cfg.seed)
    twin, twin_loss, *_ = make_agent(cfg, train_env)
    twin_updater = DDPGOptimizerStep(
        twin_loss,
        obs_normalizer=twin.obs_normalizer,
        goal_normalizer=twin.goal_normalizer,
        actor_lr=cfg.actor_lr,
        critic_lr=cfg.critic_lr,
        polyak=cfg.polyak,
        implementation="loss_module",
    )
    buffer, sampler = make_buffer(cfg)
    pool = proposer = None
    if cfg.method == "hgg":
        pool, proposer, _ = make_goal_proposal(cfg, nets, train_env, eval_env)
        with torch.no_grad():
            fill_pool(pool, train_env, horizon)
    behaviour = TensorDictSequential(nets.actor, exploration)
    times = defaultdict(list)
    proposer_time = [0.0]
    if proposer is not None:
        propose = proposer.propose

        def timed_propose(*args, **kwargs):
            start = time.perf_counter()
            out = propose(*args, **kwargs)
            proposer_time[0] += time.perf_counter() - start
            return out

        proposer.propose = timed_propose

    for _ in range(cycles):
        proposer_time[0] = 0.0
        cycle_start = start = time.perf_counter()
        with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
            rollout = train_env.rollout(horizon, behaviour, break_when_any_done=False)
        times["rollout"].append(time.perf_counter() - start - proposer_time[0])
        times["proposer"].append(proposer_time[0])

        start = time.perf_counter()
        buffer.extend(rollout)
        transitions = sampler.relabel(rollout)
        updater.update_normalizers(transitions)
        times["store"].append(time.perf_counter() - start)
        twin_updater.update_normalizers(transitions)

        sample_s, update_s = 0.0, {"fused": 0.0, "loss_module": 0.0}
        updaters = {"fused": updater, "loss_module": twin_updater}
        for _ in range(cfg.episodes):
            for step in range(cfg.updates_per_episode):
                start = time.perf_counter()
                batch = buffer.sample()
                sample_s += time.perf_counter() - start
                order = list(updaters) if step % 2 else list(updaters)[::-1]
                for name in order:
                    start = time.perf_counter()
                    updaters[name].update(batch)
                    update_s[name] += time.perf_counter() - start
            for name, each in updaters.items():
                start = time.perf_counter()
                each.update_target()
                update_s[name] += time.perf_counter() - start
        twin_s = update_s["loss_module"]
        times["sample"].append(sample_s)
        times["updates"].append(update_s["fused"])
        times["updates_loss_module"].append(twin_s)

        start = time.perf_counter()
        if pool is not None:
            pool.add(rollout)
        times["pool"].append(time.perf_counter() - start)

        start = time.perf_counter()
        evaluate(eval_env, nets.actor, horizon)
        times["evaluation"].append(time.perf_counter() - start)
        times["total"].append(time.perf_counter() - cycle_start - twin_s)
        times["total_with_loss_module"].append(times["total"][-1] - update_s["fused"] + twin_s)
    train_env.close()
    eval_env.close()
    return {phase: statistics.median(values) for phase, values in times.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    figures = {name: run(dict(options), args.cycles) for name, options in CONFIGS.items()}
    print(f"One cycle (K=50, 1000 updates, 100 test episodes), median of {args.cycles} cycles, s:")
    print(f"  {'phase':24s}" + "".join(f"{name:>12s}" for name in figures))
    for phase in (*PHASES, *EXTRA):
        print(f"  {phase:24s}" + "".join(f"{f[phase]:12.3f}" for f in figures.values()))
    ratios = {
        name: {
            "updates_loss_module_over_fused": f["updates_loss_module"] / f["updates"],
            "cycle_loss_module_over_fused": f["total_with_loss_module"] / f["total"],
        }
        for name, f in figures.items()
    }
    for name, r in ratios.items():
        print(
            f"  {name}: updates loss_module / fused {r['updates_loss_module_over_fused']:.2f}x,"
            f" cycle {r['cycle_loss_module_over_fused']:.2f}x"
        )
    data = {}
    data["cycle"] = {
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
        "ratios": {
            name: {key: round(value, 3) for key, value in r.items()} for name, r in ratios.items()
        },
    }
    merge_results(data)


if __name__ == "__main__":
    main()
