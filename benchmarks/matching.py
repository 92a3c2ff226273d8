"""Timings of HGG's matching and of one full goal-proposer update.

* "matching": K=50 targets x N=1000 trajectories, random costs. The pruned
  networkx min-cost flow of ``bipartite_matching`` against the same min-cost
  flow on the dense graph (all K*N edges) and scipy's ``linear_sum_assignment``;
  all three must reach the same optimum.
* "proposer": one ``HGGGoalProposer.propose`` on a full pool (1000
  trajectories x 51 states) with 3x256 MLP actor and critic on Fetch-sized
  inputs (observation 25, goal 3, action 4), split into value evaluation,
  cost matrix and matching.

Run: ``.venv/bin/python benchmarks/matching.py`` (single thread); merges its
two keys into ``benchmarks/results.json``.
"""

from __future__ import annotations

import json
import math
import statistics
import time

import networkx as nx
import numpy as np
import torch
from results_file import merge_results  # noqa: E402
from scipy.optimize import linear_sum_assignment
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP

from torchrl_hgg.matching import _exact_integer_weights, bipartite_matching
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.proposer import HGGGoalProposer

K, N = 50, 1000
OBS, GOAL, ACTION, HORIZON = 25, 3, 4, 50


def timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, 1e3 * (time.perf_counter() - start)


def dense_networkx(cost: np.ndarray) -> np.ndarray:
    """The same exact-integer min-cost flow, on all K*N row-column edges."""
    rows, cols = cost.shape
    weights = _exact_integer_weights(cost.ravel())
    graph = nx.DiGraph()
    graph.add_node("s", demand=-rows)
    graph.add_node("t", demand=rows)
    graph.add_edges_from(("s", ("r", i), {"capacity": 1}) for i in range(rows))
    graph.add_edges_from(
        (("r", e // cols), ("c", e % cols), {"capacity": 1, "weight": w})
        for e, w in enumerate(weights)
    )
    graph.add_edges_from((("c", j), "t", {"capacity": 1}) for j in range(cols))
    flow = nx.min_cost_flow(graph)
    return np.array([next(v[1] for v, f in flow[("r", i)].items() if f) for i in range(rows)])


def total(cost, columns) -> float:
    return math.fsum(cost[np.arange(cost.shape[0]), np.asarray(columns)])


def bench_matching(repeats: int = 5, dense_repeats: int = 3) -> dict:
    rng = np.random.default_rng(0)
    costs = [rng.random((K, N)) for _ in range(repeats)]
    pruned_ms, dense_ms, scipy_ms = [], [], []
    for r, cost in enumerate(costs):
        pruned, ms = timed(bipartite_matching, cost)
        pruned_ms.append(ms)
        (_, cols), ms = timed(linear_sum_assignment, cost)
        scipy_ms.append(ms)
        assert abs(total(cost, pruned.numpy()) - total(cost, cols)) < 1e-12
        if r < dense_repeats:
            dense, ms = timed(dense_networkx, cost)
            dense_ms.append(ms)
            assert abs(total(cost, pruned.numpy()) - total(cost, dense)) < 1e-12
    pruned, dense, lsa = (statistics.median(x) for x in (pruned_ms, dense_ms, scipy_ms))
    return {
        "K": K,
        "N": N,
        "repeats": repeats,
        "dense_repeats": dense_repeats,
        "bipartite_matching_ms": round(pruned, 2),
        "dense_networkx_ms": round(dense, 1),
        "scipy_linear_sum_assignment_ms": round(lsa, 3),
        "speedup_vs_dense_networkx": round(dense / pruned, 1),
        "slowdown_vs_scipy": round(pruned / lsa, 1),
        "same_optimum": True,
    }


def mlp(in_features: int, out_features: int, activation_last=None) -> nn.Module:
    net = MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=[256, 256, 256],
        activation_class=nn.ReLU,
    )
    return nn.Sequential(net, activation_last) if activation_last is not None else net


class Concat(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, *inputs):
        return self.net(torch.cat(inputs, dim=-1))


def bench_proposer(repeats: int = 5) -> dict:
    torch.manual_seed(0)
    actor = TensorDictModule(
        Concat(mlp(OBS + GOAL, ACTION, nn.Tanh())), ["observation", "desired_goal"], ["action"]
    )
    critic = TensorDictModule(
        Concat(mlp(OBS + GOAL + ACTION, 1)),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    pool = TrajectoryPool(N)
    ag = torch.cumsum(0.01 * torch.randn(N, HORIZON + 1, GOAL), dim=1) + torch.tensor(
        [1.3, 0.75, 0.42]
    )
    ag[:, -1] += 0.05  # every trajectory moved enough to enter
    pool.extend(ag, initial_observation=torch.randn(N, OBS))
    assert len(pool) == N
    proposer = HGGGoalProposer(
        actor, critic, pool, d_max=0.5, goal_noise_std=0.05, goal_noise_dims=(0, 1)
    )
    initial = torch.tensor([1.3, 0.75, 0.42]) + 0.05 * torch.randn(K, GOAL)
    target = torch.tensor([1.3, 0.75, 0.42]) + 0.15 * torch.randn(K, GOAL)
    data = pool.trajectories()
    proposer.propose(initial, target)  # warm-up
    parts = {"values": [], "cost_matrix": [], "matching": [], "total": []}
    for _ in range(repeats):
        values, ms = timed(
            proposer.trajectory_values, data["achieved_goals"], data["initial_observation"]
        )
        parts["values"].append(ms)
        (cost, _), ms = timed(proposer.cost_matrix, initial, target, data["achieved_goals"], values)
        parts["cost_matrix"].append(ms)
        _, ms = timed(bipartite_matching, cost, capacity=torch.ones(N, dtype=torch.long))
        parts["matching"].append(ms)
        _, ms = timed(proposer.propose, initial, target)
        parts["total"].append(ms)
    medians = {k: statistics.median(v) for k, v in parts.items()}
    return {
        "K": K,
        "pool_trajectories": N,
        "states_per_trajectory": HORIZON + 1,
        "obs_dim": OBS,
        "goal_dim": GOAL,
        "action_dim": ACTION,
        "mlp": "3x256 ReLU",
        "repeats": repeats,
        "total_ms": round(medians["total"], 1),
        "value_evaluation_ms": round(medians["values"], 1),
        "cost_matrix_ms": round(medians["cost_matrix"], 1),
        "matching_ms": round(medians["matching"], 1),
    }


def main() -> None:
    torch.set_num_threads(1)
    results = {}
    results["matching"] = {**bench_matching(), "threads": 1}
    print("matching:", json.dumps(results["matching"], indent=2))
    results["proposer"] = {**bench_proposer(), "threads": 1}
    print("proposer:", json.dumps(results["proposer"], indent=2))
    merge_results(results)


if __name__ == "__main__":
    main()
