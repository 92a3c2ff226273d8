"""The stacked training cycle (issue #43): every seed's cycle, one env step / forward / update."""

import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_hgg import HERDDPGLoss, HGGTransform, make_actor_critic
from torchrl_hgg.episodes import MASK_KEY
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.proposer import HGGGoalProposer
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
from torchrl_hgg.stacked_cycle import StackedTrainingCycle
from torchrl_hgg.stacking import (
    StackedDDPG,
    StackedHERExploration,
    StackedProposers,
    seed_blocks,
)
from torchrl_hgg.testing import make_point_env, point_reward_fn

K, HORIZON = 3, 20


def seed_parts(seed):
    torch.manual_seed(seed)
    nets = make_actor_critic(2, 2, 2, hidden_sizes=(16, 16))
    loss = HERDDPGLoss(nets.actor, nets.critic)
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(point_reward_fn()), capacity=30, batch_size=16
    )
    buffer.set_rng(torch.Generator().manual_seed(100 + seed))
    proposer = HGGGoalProposer(
        nets.actor, nets.critic, TrajectoryPool(), d_max=2.0,
        generator=torch.Generator().manual_seed(200 + seed),
    )  # fmt: skip
    return loss, buffer, proposer


def make_stack(seeds, schedule="episode", cycles=3, hgg=True, **env_kwargs):
    parts = [seed_parts(seed) for seed in seeds]
    stack = StackedDDPG([loss for loss, _, _ in parts])
    envs_per_seed = K if schedule == "episode" else 1
    env = make_point_env(
        num_envs=len(seeds) * envs_per_seed, seed=seed_blocks(seeds, envs_per_seed), **env_kwargs
    )
    if hgg:
        env = TransformedEnv(
            env, HGGTransform(StackedProposers([p for _, _, p in parts]), point_reward_fn())
        )
    exploration = StackedHERExploration(
        stack, [torch.Generator().manual_seed(300 + seed) for seed in seeds]
    )
    cycle = StackedTrainingCycle(
        env, stack, [b for _, b, _ in parts], exploration,
        episodes=K, horizon=HORIZON, updates_per_episode=2, warmup_steps=60, schedule=schedule,
    )  # fmt: skip
    results = [cycle.run() for _ in range(cycles)]
    return cycle, parts, results


@pytest.mark.parametrize("schedule", ["episode", "cycle"])
def test_a_seed_runs_the_same_whichever_seeds_run_beside_it(schedule):
    """Seed 5 alone and seed 5 between seeds 3 and 9: the same episodes, losses, pool and
    networks, to the last bit (nothing of a seed depends on its neighbours)."""
    alone, alone_parts, alone_results = make_stack([5], schedule)
    beside, beside_parts, beside_results = make_stack([3, 5, 9], schedule)
    assert alone_results[-1]["updates"][0] > 0  # the comparison covers updates
    for a, b in zip(alone_results, beside_results, strict=True):
        assert torch.equal(
            a["episodes"][0]["next", "achieved_goal"], b["episodes"][1]["next", "achieved_goal"]
        )
        assert torch.equal(a["episodes"][0]["desired_goal"], b["episodes"][1]["desired_goal"])
        assert torch.equal(a["loss_value"][0], b["loss_value"][1])
    alone.stack.export()
    beside.stack.export()
    expected, got = alone_parts[0][0].state_dict(), beside_parts[1][0].state_dict()
    assert all(torch.equal(expected[k], got[k]) for k in expected)
    pools = alone_parts[0][2].pool, beside_parts[1][2].pool
    assert len(pools[0]) == len(pools[1]) > 0
    assert torch.equal(
        pools[0].trajectories()["achieved_goals"], pools[1].trajectories()["achieved_goals"]
    )


def test_each_seed_stores_and_proposes_from_its_own_block():
    cycle, parts, results = make_stack([0, 1], cycles=4)
    episodes = results[-1]["episodes"]
    for seed, (_, buffer, proposer) in enumerate(parts):
        # The buffer's newest K episodes are the cycle's episodes of this seed.
        stored = buffer[len(buffer) - K : len(buffer)]
        assert torch.equal(stored["next", "achieved_goal"], episodes[seed]["next", "achieved_goal"])
        # The exploration goals came from this seed's own matching.
        torch.testing.assert_close(
            proposer.last_match["exploration_goal"], episodes[seed][:, 0]["desired_goal"]
        )
        assert len(proposer.pool) == 4 * K
    assert not torch.equal(episodes[0]["desired_goal"], episodes[1]["desired_goal"])


@pytest.mark.parametrize("schedule", ["episode", "cycle"])
def test_episodes_that_end_early_are_stored_padded_per_seed(schedule):
    cycle, parts, results = make_stack(
        [0, 1],
        schedule,
        cycles=2,
        hgg=False,
        terminate_on_success=True,
        goal_center=(0.1, 0.0),
        distance_threshold=0.25,
    )
    masks = [
        r["episodes"].get(MASK_KEY, torch.ones(2, K, HORIZON, dtype=torch.bool)) for r in results
    ]
    lengths = torch.stack(masks).sum(-1)  # [cycles, S, K]
    assert bool((lengths < HORIZON).any()), "no episode ended early: the test env is wrong"
    for result, cycle_lengths in zip(results, lengths, strict=True):
        ended = result["episodes"]["next", "done"].squeeze(-1)
        for seed in range(2):
            for row in range(K):
                # Each episode's valid steps end at its first done.
                length = int(cycle_lengths[seed, row])
                assert ended[seed, row, length - 1] and not ended[seed, row, : length - 1].any()
    for seed, (_, buffer, _) in enumerate(parts):
        assert buffer.num_transitions == int(lengths[:, seed].sum())


def test_a_stack_refuses_parts_that_do_not_fit():
    parts = [seed_parts(seed) for seed in (0, 1)]
    stack = StackedDDPG([loss for loss, _, _ in parts])
    exploration = StackedHERExploration(stack, [torch.Generator(), torch.Generator()])
    buffers = [b for _, b, _ in parts]
    with pytest.raises(ValueError, match="batch size \\[6\\], got \\[4\\]"):
        StackedTrainingCycle(make_point_env(num_envs=4), stack, buffers, exploration,
                             episodes=K, horizon=HORIZON, schedule="episode")  # fmt: skip
    with pytest.raises(ValueError, match="batch \\(5 envs\\) must hold every one of the 2 seeds"):
        StackedTrainingCycle(make_point_env(num_envs=5), stack, buffers, exploration,
                             episodes=K, horizon=HORIZON)  # fmt: skip
    with pytest.raises(
        ValueError, match="a replay buffer of its own, got 2 buffers \\(1 distinct\\)"
    ):
        StackedTrainingCycle(make_point_env(num_envs=6), stack, [buffers[0]] * 2, exploration,
                             episodes=K, horizon=HORIZON, schedule="episode")  # fmt: skip
    with pytest.raises(ValueError, match="horizon=10 but the env ends its episodes after 20"):
        StackedTrainingCycle(make_point_env(num_envs=6), stack, buffers, exploration,
                             episodes=K, horizon=10, schedule="episode")  # fmt: skip
    with pytest.raises(ValueError, match="generators must be 2 torch.Generator"):
        StackedHERExploration(stack, [torch.Generator()])
