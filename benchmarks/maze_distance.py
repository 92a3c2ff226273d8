"""The maze geodesic (``distance=graph`` on gymnasium-robotics' mazes): build time and goal-term cost.

HGG's goal term compares every target with every step of every pool
trajectory: ``K x P x (T + 1)`` distances per matching, ``T = 300`` on
PointMaze. For the maze's grid geodesic (``torchrl_hgg/envs/maze.py``) and
the Euclidean distance, one run times the same ``[K, 1, 1, 2] x [1, P, T + 1,
2]`` query for small pools ``P`` (medians over ``--repeats``), and the build
of the grid (all-pairs shortest paths) once per maze. The cost per distance
is flat in ``P``, so ``P = 1,000`` (the recipe's pool) is the per-pair time
times its pairs: printed as an extrapolation, not measured.

Prints the figures and writes them to benchmarks/maze_distance.json.

Run: .venv/bin/python benchmarks/maze_distance.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import gymnasium_robotics
import torch

from torchrl_hgg.distances import euclidean_distance
from torchrl_hgg.envs.maze import maze_distance

RESULTS = Path(__file__).with_name("maze_distance.json")
MAZES = (("PointMaze_UMaze-v3", 0.1), ("PointMaze_Medium-v3", 0.2))
TARGETS, STEPS, POOLS, RECIPE_POOL = 50, 301, (4, 16), 1000


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    gym.register_envs(gymnasium_robotics)
    generator = torch.Generator().manual_seed(0)
    results = {
        "machine": platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": 1,
        "mazes": {},
    }
    for env_id, spacing in MAZES:
        env = gym.make(env_id)
        start = time.perf_counter()
        graph = maze_distance(env, spacing=spacing, stencil=2)
        build = time.perf_counter() - start
        row = {"spacing": spacing, "grid_nodes": int(graph.nodes.shape[0]), "build_s": build}
        half = torch.as_tensor(graph.high)
        targets = (torch.rand(TARGETS, 1, 1, 2, generator=generator) * 2 - 1) * half
        for pool in POOLS:
            points = (torch.rand(1, pool, STEPS, 2, generator=generator) * 2 - 1) * half
            pairs = TARGETS * pool * STEPS
            seconds = {
                name: timed(lambda d=distance, p=points, t=targets: d(t, p), args.repeats)
                for name, distance in (("graph", graph), ("euclidean", euclidean_distance))
            }
            row[f"pool_{pool}"] = {
                "pairs": pairs,
                **{f"{name}_s": value for name, value in seconds.items()},
                "graph_over_euclidean": seconds["graph"] / seconds["euclidean"],
            }
        largest = row[f"pool_{POOLS[-1]}"]
        per_pair = largest["graph_s"] / largest["pairs"]
        row["extrapolated_graph_s_at_recipe_pool"] = per_pair * TARGETS * RECIPE_POOL * STEPS
        results["mazes"][env_id] = row
        print(env_id, json.dumps(row, indent=1))
    RESULTS.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
