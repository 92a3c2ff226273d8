"""One env's step: alone in a batch of one, or as the one stepping env of 50.

``schedule=episode`` steps one of the K = 50 exploration envs at a time
through TorchRL's partial step (a ``"_step"`` mask over the batch). Would a
batch of one, stepping the same env without a mask, cost less per step? This
times ``env.step`` (plus ``step_mdp``) of the recipe's FetchPush-interval env
(``make_env``: TorchRL's ``GymWrapper`` over the simulator's vector env,
``DoubleToFloat``) with random actions, three ways: 50 envs with one
stepping, one env, and 50 envs all stepping (per env-step). The layouts
alternate in blocks of 25 steps (each block from a fresh reset), median over
blocks. One thread.

Prints the figures and merges them under "partial_step" into
benchmarks/results.json.

Run: .venv/bin/python benchmarks/partial_step.py [--blocks 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from results_file import merge_results

from torchrl_hgg import make_env

STEPS_PER_BLOCK = 25


class Layout:
    def __init__(self, num_envs: int, stepping: int):
        self.env = make_env("FetchPush", "interval", num_envs=num_envs, seed=0)
        self.stepping = stepping
        self.mask = None
        if stepping < num_envs:
            self.mask = torch.zeros(self.env.batch_size, dtype=torch.bool)
            self.mask[:stepping] = True
        self.action = self.env.full_action_spec["action"].rand()
        self.times: list[float] = []

    def block(self) -> None:
        state = self.env.reset()
        start = time.perf_counter()
        for _ in range(STEPS_PER_BLOCK):
            state.set("action", self.action)
            if self.mask is not None:
                state.set("_step", self.mask)
            state = self.env.step(state)
            state.pop("_step", None)
            state = self.env.step_mdp(state)
        self.times.append((time.perf_counter() - start) / (STEPS_PER_BLOCK * self.stepping))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    layouts = {
        "one_of_50": Layout(50, 1),
        "batch_of_one": Layout(1, 1),
        "all_50_per_env": Layout(50, 50),
    }
    for layout in layouts.values():  # warm-up
        layout.block()
        layout.times.clear()
    for _ in range(args.blocks):
        for layout in layouts.values():
            layout.block()
    us = {name: 1e6 * statistics.median(layout.times) for name, layout in layouts.items()}
    print(f"env.step + step_mdp, FetchPush-interval, median of {args.blocks} blocks:")
    print(f"  one env of 50 stepping (partial step): {us['one_of_50']:8.0f} us")
    print(f"  a batch of one env:                    {us['batch_of_one']:8.0f} us")
    print(f"  50 envs all stepping, per env:         {us['all_50_per_env']:8.0f} us")
    print(f"  batch of one / partial step:           {us['batch_of_one'] / us['one_of_50']:8.2f}")
    merge_results(
        {
            "partial_step": {
                "blocks": args.blocks,
                "steps_per_block": STEPS_PER_BLOCK,
                "threads": 1,
                **{f"{name}_us": round(value, 1) for name, value in us.items()},
                "batch_of_one_over_partial": round(us["batch_of_one"] / us["one_of_50"], 3),
            }
        }
    )


if __name__ == "__main__":
    main()
