"""One cycle's training work per seed: torchrl-hgg single and stacked, and Stable-Baselines3.

The work of one cycle (appendix C.1), the same in each: 50 FetchPush-interval
episodes of 50 steps, each followed by 20 DDPG + HER updates on minibatches of
256 (actor and critic 3x256, Adam 1e-3, gamma 0.98, polyak 0.95, "future"
relabelling), from a buffer warm with one earlier cycle, on one thread, no
test episodes:

- ``torchrl_hgg``: the recipe's ``TrainingCycle`` (HER, ``schedule=episode``);
- ``torchrl_hgg stacked S``: the recipe's stack of S seeds
  (``StackedTrainingCycle``), its cycle's seconds divided by S;
- ``sb3``: Stable-Baselines3's ``DDPG`` with its ``HerReplayBuffer``
  (``n_sampled_goal=4``: 80 % of goals relabelled, as ours), Gaussian action
  noise of 0.2, ``train_freq=(1, "episode")`` and ``gradient_steps=20``:
  ``learn`` over 2,500 steps. SB3 normalises no input and explores without
  uniform random actions, so its cycle does a little less than ours.

The configurations take turns, one cycle each, ``--cycles`` times, so that a
change in the machine's load falls on all of them; the figures are medians.
Prints seconds per seed-cycle and the ratios, and merges them under
"sb3_comparison" into benchmarks/results.json. Needs the ``benchmarks``
extra (``pip install -e '.[benchmarks]'``), and both cores free for figures
worth quoting.

Run: .venv/bin/python benchmarks/sb3_comparison.py [--cycles 3] [--stacks 2 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from results_file import merge_results

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes.factories import (  # noqa: E402
    make_agent,
    make_buffer,
    make_envs,
    make_training_cycle,
    seed_everything,
)
from recipes.hgg import Config, seed_configs  # noqa: E402
from recipes.stacked import make_stack  # noqa: E402
from torchrl_hgg import env_id  # noqa: E402

EPISODES, HORIZON, UPDATES = 50, 50, 20


def recipe_config(**options) -> Config:
    cfg = Config(task="FetchPush", distribution="interval", method="her", prioritization="none")
    for key, value in {"warmup_steps": 0, "eval_episodes": 1, **options}.items():
        setattr(cfg, key, value)
    cfg.rollout_batch = cfg.episodes
    return cfg


class Single:
    def __init__(self):
        cfg = recipe_config()
        seed_everything(cfg.seed)
        train_env, _ = make_envs(cfg)
        nets, loss, optimizer_step, exploration = make_agent(cfg, train_env)
        buffer, _ = make_buffer(cfg, sample_keys=loss.in_keys)
        self.cycle = make_training_cycle(cfg, train_env, nets, exploration, buffer, optimizer_step)
        self.seeds = 1

    def run(self) -> None:
        self.cycle.run()


class Stacked:
    def __init__(self, size: int):
        cfg = recipe_config(seeds=list(range(size)))
        self.cycle = make_stack(cfg, seed_configs(cfg)).training
        self.seeds = size

    def run(self) -> None:
        self.cycle.run()


class StableBaselines:
    def __init__(self):
        import gymnasium as gym
        import numpy as np
        from stable_baselines3 import DDPG, HerReplayBuffer
        from stable_baselines3.common.noise import NormalActionNoise

        env = gym.make(env_id("FetchPush", "interval"))
        actions = env.action_space.shape[0]
        self.model = DDPG(
            "MultiInputPolicy",
            env,
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
            learning_rate=1e-3,
            buffer_size=EPISODES * HORIZON * 10,
            batch_size=256,
            gamma=0.98,
            tau=0.05,
            train_freq=(1, "episode"),
            gradient_steps=UPDATES,
            learning_starts=HORIZON,
            action_noise=NormalActionNoise(np.zeros(actions), 0.2 * np.ones(actions)),
            policy_kwargs={"net_arch": [256, 256, 256]},
            device="cpu",
            seed=0,
        )
        self.seeds = 1

    def run(self) -> None:
        self.model.learn(EPISODES * HORIZON, reset_num_timesteps=False)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3)
    parser.add_argument("--stacks", type=int, nargs="*", default=[5])
    args = parser.parse_args()
    torch.set_num_threads(1)
    setups = {"torchrl_hgg": Single(), "sb3": StableBaselines()}
    setups |= {f"torchrl_hgg stacked {size}": Stacked(size) for size in args.stacks}
    for setup in setups.values():  # the untimed cycle that warms the buffers
        setup.run()
    seconds = {name: [] for name in setups}
    for _ in range(args.cycles):
        for name, setup in setups.items():
            start = time.perf_counter()
            setup.run()
            seconds[name].append((time.perf_counter() - start) / setup.seeds)
    per_seed = {name: statistics.median(values) for name, values in seconds.items()}
    print(f"One cycle's training work per seed (median of {args.cycles}), one thread:")
    for name, value in per_seed.items():
        print(f"  {name:24s} {value:6.2f} s   sb3 / this: {per_seed['sb3'] / value:.2f}x")
    merge_results(
        {
            "sb3_comparison": {
                "task": "FetchPush-interval",
                "episodes": EPISODES,
                "updates_per_episode": UPDATES,
                "cycles": args.cycles,
                "threads": 1,
                "seconds_per_seed_cycle": {k: round(v, 2) for k, v in per_seed.items()},
                "sb3_over": {k: round(per_seed["sb3"] / v, 2) for k, v in per_seed.items()},
            }
        }
    )


if __name__ == "__main__":
    main()
