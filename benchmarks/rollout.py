"""Rollout throughput: K = 50 batched FetchPush-interval envs through TorchRL vs raw gymnasium.

TorchRL: ``make_env("FetchPush", "interval", num_envs=50)`` rolled out for one
50-step episode by ``env.rollout(50, policy, break_when_any_done=False)``, with
the policy of the recipe (the 3x256 actor followed by ``HERExploration``) and,
to separate the policy's cost from the env's, with random actions (no policy).
Raw: the same 50 gymnasium envs in a ``gymnasium.vector.SyncVectorEnv`` (autoreset
off, as inside ``make_env``), reset and stepped 50 times with random actions,
and once more with the same actor and exploration evaluated on the raw
observations. Episodes of each kind are interleaved; figures are medians of
env steps per second. Then profiles one TorchRL rollout with cProfile and
prints where its time goes.

Prints the figures and merges them under "rollout" into benchmarks/results.json.

Run: .venv/bin/python benchmarks/rollout.py
"""

from __future__ import annotations

import cProfile
import pstats
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from results_file import merge_results  # noqa: E402
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_hgg import env_id, make_env
from torchrl_hgg.exploration import HERExploration
from torchrl_hgg.networks import make_actor_critic

K, HORIZON, REPEATS = 50, 50, 5
TASK, DISTRIBUTION = "FetchPush", "interval"


def raw_vector_env() -> gym.vector.SyncVectorEnv:
    name = env_id(TASK, DISTRIBUTION)
    return gym.vector.SyncVectorEnv(
        [lambda: gym.make(name) for _ in range(K)],
        autoreset_mode=gym.vector.AutoresetMode.DISABLED,
    )


def raw_episode(envs: gym.vector.SyncVectorEnv, seed: int, policy=None) -> None:
    obs, _ = envs.reset(seed=seed)
    for _ in range(HORIZON):
        if policy is None:
            action = envs.action_space.sample()
        else:
            action = policy(obs)
        obs, *_ = envs.step(action)


def raw_policy(actor, exploration):
    """The same actor and exploration on numpy observations, outside any TorchRL env."""

    def act(obs: dict) -> np.ndarray:
        td = TensorDict(
            observation=torch.as_tensor(obs["observation"], dtype=torch.float32),
            desired_goal=torch.as_tensor(obs["desired_goal"], dtype=torch.float32),
            batch_size=[K],
        )
        return exploration(actor(td))["action"].numpy()

    return act


def steps_per_second(fns: dict) -> dict[str, float]:
    times = {name: [] for name in fns}
    for _ in range(REPEATS):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: K * HORIZON / statistics.median(values) for name, values in times.items()}


def profile_rollout(env, policy) -> tuple[float, dict[str, float], list[tuple[str, float]]]:
    """One rollout under cProfile: total seconds, the share of each part, and the
    functions of torchrl and tensordict with the most own time."""
    profiler = cProfile.Profile()
    profiler.enable()
    env.rollout(HORIZON, policy, break_when_any_done=False)
    profiler.disable()
    stats = pstats.Stats(profiler).stats
    cumulative = {}
    own = []
    for (filename, line, name), (_, _, own_s, cumulative_s, _) in stats.items():
        where = f"{filename.split('site-packages/')[-1]}:{line}({name})"
        cumulative[where] = cumulative_s
        if "torchrl/" in filename or "tensordict/" in filename:
            own.append((where, own_s))
    total = max(cumulative.values())

    def part(file: str, function: str) -> float:
        return sum(
            value for key, value in cumulative.items() if file in key and key.endswith(function)
        )

    parts = {
        "gymnasium step (simulator)": part("gymnasium/vector/sync_vector_env.py", "(step)"),
        "gymnasium reset": part("gymnasium/vector/sync_vector_env.py", "(reset)"),
        "policy (actor + exploration)": part("tensordict/nn/sequence.py", "(forward)"),
    }
    parts["torchrl and tensordict around the env"] = total - sum(parts.values())
    own.sort(key=lambda row: -row[1])
    return total, {name: value / total for name, value in parts.items()}, own[:12]


def main():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    env = make_env(TASK, DISTRIBUTION, num_envs=K, seed=0)
    obs_dim = env.observation_spec["observation"].shape[-1]
    goal_dim = env.observation_spec["desired_goal"].shape[-1]
    nets = make_actor_critic(obs_dim, goal_dim, env.action_spec.shape[-1])
    exploration = HERExploration(nets.actor)
    policy = TensorDictSequential(nets.actor, exploration)
    envs = raw_vector_env()
    seeds = iter(range(10_000))
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        act = raw_policy(nets.actor, exploration)
        rate = steps_per_second(
            {
                "torchrl_policy": lambda: env.rollout(HORIZON, policy, break_when_any_done=False),
                "torchrl_random": lambda: env.rollout(HORIZON, break_when_any_done=False),
                "raw_random": lambda: raw_episode(envs, next(seeds)),
                "raw_policy": lambda: raw_episode(envs, next(seeds), act),
            }
        )
        total, parts, own = profile_rollout(env, policy)
    print(f"Rollout of {K} envs x {HORIZON} steps ({TASK}-{DISTRIBUTION}), median of {REPEATS}:")
    for name, value in rate.items():
        print(f"  {name:16s} {value:8.0f} steps/s")
    ratio = rate["torchrl_policy"] / rate["raw_random"]
    env_ratio = rate["torchrl_random"] / rate["raw_random"]
    policy_ratio = rate["torchrl_policy"] / rate["raw_policy"]
    print(f"  TorchRL with policy / raw random actions: {ratio:.2f} (target >= 0.80)")
    print(f"  TorchRL random / raw random (env overhead only): {env_ratio:.2f}")
    print(f"  TorchRL with policy / raw with the same policy: {policy_ratio:.2f}")
    print(f"cProfile of one TorchRL rollout with policy ({total:.2f} s under the profiler):")
    for name, share in parts.items():
        print(f"  {100 * share:5.1f}%  {name}")
    print("  torchrl / tensordict functions with the most own time:")
    for name, seconds in own:
        print(f"  {100 * seconds / total:5.1f}%  {name}")
    data = {}
    data["rollout"] = {
        "num_envs": K,
        "horizon": HORIZON,
        "task": f"{TASK}-{DISTRIBUTION}",
        "repeats": REPEATS,
        "threads": 1,
        **{f"{name}_steps_per_s": round(value) for name, value in rate.items()},
        "torchrl_policy_over_raw_random": round(ratio, 3),
        "torchrl_random_over_raw_random": round(env_ratio, 3),
        "torchrl_policy_over_raw_policy": round(policy_ratio, 3),
        "profile_shares": {name: round(share, 3) for name, share in parts.items()},
    }
    merge_results(data)


if __name__ == "__main__":
    main()
