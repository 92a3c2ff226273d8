"""DDPG + HER with a TorchRL Collector, and HGG in five more lines.

Ren et al., "Exploration via Hindsight Goal Generation", NeurIPS 2019: HGG
keeps DDPG + HER and only changes the goals the agent explores toward. This is
the training loop of TorchRL's ``sota-implementations/ddpg`` for a
goal-conditioned task: each cycle a ``Collector`` gathers K whole episodes as
one batch, a ``TensorDictReplayBuffer`` stores them with a sampler that
relabels goals in hindsight, and the cycle's updates run (20 per episode).
``--method hgg`` adds HGG, the lines marked ``# HGG``.

    python examples/ddpg_hgg.py                      # HGG+EBP on FetchPush-interval, 2,000 episodes
    python examples/ddpg_hgg.py --method her --prioritization none --seed 1
    python examples/ddpg_hgg.py --cycles 2 --episodes 2 --warmup-steps 100 \\
        --updates-per-episode 2 --batch-size 16 --hidden-size 16 --eval-episodes 2  # seconds

At equal settings a run is the recipe's, number for number: ``python
recipes/hgg.py schedule=cycle normalizer_next_observation=false
goal_noise_empty_pool=false method=hgg`` (or ``method=her``) makes the same
matchings, stores the same episodes and ends with the same networks,
optimiser states, random streams and progress figures
(``tests/test_examples.py``). The defaults are the settings of
``results/fetchpush_interval/hgg+ebp-s0``.
"""

from __future__ import annotations

import argparse
import random
import time

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_hgg import (
    DDPGOptimizerStep,
    HERDDPGLoss,
    HERExploration,
    HERSampler,
    HGGGoalProposer,
    HGGTransform,
    TrajectoryEnergy,
    TrajectoryPool,
    evaluate,
    goal_space_diameter,
    make_actor_critic,
    make_env,
    make_goal_env,
    make_reward_fn,
    task_spec,
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; the defaults are the paper's settings (appendix C) at 2,000 episodes."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="FetchPush")
    parser.add_argument("--distribution", default="interval")
    parser.add_argument("--method", choices=("hgg", "her"), default="hgg")
    parser.add_argument("--prioritization", choices=("energy", "none"), default="energy")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cycles", type=int, default=40)
    parser.add_argument("--episodes", type=int, default=50, help="K, episodes per cycle")
    parser.add_argument("--warmup-steps", type=int, default=10_000)
    parser.add_argument("--updates-per-episode", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--buffer-size", type=int, default=10_000, help="episodes kept")
    parser.add_argument("--hidden-size", type=int, default=256)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    return parser.parse_args(argv)


def mean_losses(losses: list) -> tuple[float, float]:
    """Mean actor and critic losses of a cycle's updates (``nan`` without updates)."""
    if not losses:
        return float("nan"), float("nan")
    mean = torch.stack([loss.select("loss_actor", "loss_value") for loss in losses]).mean()
    return mean["loss_actor"].item(), mean["loss_value"].item()


def train(args: argparse.Namespace) -> dict:
    """Trains as ``args`` says, printing a line per cycle.

    Returns:
        a dict with ``"history"`` (one dict of figures per cycle) and the
        trained pieces: ``"loss_module"``, ``"optimizer_step"``, ``"buffer"``,
        ``"pool"`` (``None`` for HER), ``"env"`` and ``"eval_env"``.
    """
    torch.set_num_threads(args.threads)
    seed = args.seed
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    spec = task_spec(args.task, args.distribution)
    horizon, K = spec.horizon, args.episodes
    reward_fn = make_reward_fn(spec.env_id)

    # The env must not end an episode itself: a Collector resets done envs inside its batch,
    # before this loop's updates, and HGG's matching would then score the next targets with
    # the critic of a cycle earlier than the recipe's. Its time limit lies one step past the
    # horizon; the Collector marks each batch's last frame done (set_truncated) and the loop
    # resets the envs after the updates, as the recipe's next rollout does.
    env = make_goal_env(
        spec.env_id, num_envs=K, seed=seed, device=args.device, max_episode_steps=horizon + 1
    )
    # Test episodes draw from their own stream (the recipe's seed offset).
    eval_env = make_env(
        args.task,
        args.distribution,
        num_envs=args.eval_episodes,
        seed=seed + 1_000_003,
        device=args.device,
    )

    action_dim = env.action_spec.shape[-1]
    space = env.action_spec.space  # one bound per env: the first env's are everyone's
    low, high = space.low.reshape(-1, action_dim)[0], space.high.reshape(-1, action_dim)[0]
    actor, critic, obs_norm, goal_norm = make_actor_critic(
        env.observation_spec["observation"].shape[-1],
        env.observation_spec["desired_goal"].shape[-1],
        action_dim,
        action_low=low,
        action_high=high,
        hidden_sizes=(args.hidden_size,) * 3,
        device=args.device,
    )
    # TorchRL's DDPGLoss has no action penalty or return clip and would run its target networks
    # on frozen normaliser statistics; HERDDPGLoss and its optimiser step are the HER baselines'.
    loss_module = HERDDPGLoss(actor, critic)
    optimizer_step = DDPGOptimizerStep(
        loss_module, obs_normalizer=obs_norm, goal_normalizer=goal_norm
    )
    # The HER baselines' exploration (random actions or Gaussian noise), in their draw order.
    policy = TensorDictSequential(actor, HERExploration(actor))

    # TorchRL's own buffer carries the HER sampler: every batch below is K whole episodes, one
    # per row, so each stored item is one episode and a relabelled goal never leaves its episode.
    # (torchrl_hgg.TrajectoryReplayBuffer cuts batches that straddle episodes; none do here.)
    energy_fn = None
    if args.prioritization == "energy":  # EBP: episodes drawn by trajectory energy, the task's
        energy_fn = TrajectoryEnergy(
            goal_kind=spec.goal_kind, height_index=spec.height_index, clip_energy=spec.energy_clip
        )
    sampler = HERSampler(reward_fn, prioritization=args.prioritization, energy_fn=energy_fn)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(args.buffer_size, device=args.device),
        sampler=sampler,
        batch_size=args.batch_size,
    )

    proposer = None
    if args.method == "hgg":  # HGG: these two statements and `proposer.pool.add` below
        # d_max from resets of the target distribution, and a noise stream of its own: the recipe's.
        proposer = HGGGoalProposer(actor, critic, TrajectoryPool(), goal_noise_std=0.05,
            goal_noise_dims=spec.goal_noise_dims, generator=torch.Generator().manual_seed(seed),
            d_max=goal_space_diameter(eval_env, spec.diameter_resets))  # fmt: skip
        env = env.append_transform(HGGTransform(proposer, reward_fn, feed_pool=False))

    frames_per_batch = K * horizon
    # Building a Collector calls the policy once (to find its output keys): fork_rng keeps that
    # call's exploration noise out of the random stream that training draws from.
    with torch.random.fork_rng():
        collector = Collector(
            env,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=args.cycles * frames_per_batch,
            init_random_frames=args.warmup_steps,  # uniformly random actions, whole cycles
            set_truncated=True,
            auto_register_policy_transforms=False,  # a stateless policy: no InitTracker
        )
    history, started = [], time.perf_counter()
    for cycle, batch in enumerate(collector):
        episodes = batch.reshape(-1, horizon)  # [K, horizon] (one env has no batch dimension)
        # No done reached the transform inside the batch (feed_pool=False): the pool is fed
        # here, before the reset that matches the next targets.
        if args.method == "hgg":  # HGG
            proposer.pool.add(episodes)
        buffer.extend(episodes)
        # The normalisers see what training sees: one prioritised, relabelled batch per episode.
        for _ in range(K):
            optimizer_step.update_normalizers(buffer.sample())
        losses = []
        # Updates once warmup_steps transitions are in, counting this batch, as the recipe does.
        if (cycle + 1) * frames_per_batch >= args.warmup_steps:
            for _ in range(K):
                for _ in range(args.updates_per_episode):
                    losses.append(optimizer_step.update(buffer.sample()))
                optimizer_step.update_target()

        first = episodes[:, 0]
        targets = first.get("target_goal", first["desired_goal"])  # HGG keeps the env's goal
        reached = reward_fn(episodes["next", "achieved_goal"][:, -1], targets) == 0
        test_success, test_distance = evaluate(eval_env, actor, horizon)
        loss_actor, loss_value = mean_losses(losses)
        history.append(
            {
                "cycle": cycle,
                "episode": (cycle + 1) * K,
                "test_success": test_success,
                "test_goal_distance": test_distance,
                "train_success": reached.float().mean().item(),
                "goal_distance": (first["desired_goal"] - targets).norm(dim=-1).mean().item(),
                "loss_actor": loss_actor,
                "loss_value": loss_value,
                "pool_size": len(proposer.pool) if proposer is not None else 0,
            }
        )
        row = history[-1]
        print(
            f"cycle {cycle + 1}/{args.cycles} episodes {row['episode']} "
            f"test_success {test_success:.2f} train_success {row['train_success']:.2f} "
            f"goal_distance {row['goal_distance']:.3f} pool {row['pool_size']} "
            f"loss_value {row['loss_value']:.4f} {time.perf_counter() - started:.0f}s",
            flush=True,
        )
        # The next K episodes start now, after the updates: HGG matches their targets with the
        # critic just trained. (reset_at_each_iter=True would reset at the same moment, but also
        # once more on the first batch, after the Collector's own reset on construction.)
        if cycle + 1 < args.cycles:
            collector.reset()
    collector.shutdown()
    return {
        "history": history,
        "loss_module": loss_module,
        "optimizer_step": optimizer_step,
        "buffer": buffer,
        "pool": proposer.pool if proposer is not None else None,
        "env": env,
        "eval_env": eval_env,
    }


if __name__ == "__main__":
    train(parse_args())
