"""Episodes that end early, end to end: terminating envs through the cycle, HGG and HER.

The point env terminating on success and gymnasium-robotics' ``PointMaze_UMaze-v3``
with ``continuing_task=False`` run a few HGG cycles under both schedules; a
TorchRL collector's ``trajs_per_batch`` batches go into the buffer as they
come. After a run the stored achieved goals are replaced by tags
``(row, step)``, so a relabelled goal names the episode and the step it came
from.
"""

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from torchrl_hgg import DDPGOptimizerStep, HERDDPGLoss, make_actor_critic, make_goal_env
from torchrl_hgg.cycle import TrainingCycle
from torchrl_hgg.envs.make import make_reward_fn
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.proposer import HGGGoalProposer
from torchrl_hgg.replay import HERSampler, TrajectoryEnergy, TrajectoryReplayBuffer
from torchrl_hgg.testing import make_point_env, point_reward_fn
from torchrl_hgg.transforms import HGGTransform

MAZE = "PointMaze_UMaze-v3"
MAZE_HORIZON = 50


def toward_goal(gain=1.0, damping=0.0):
    """Steers to the desired goal (a PD controller on the maze's (x, y, vx, vy))."""

    def act(observation, goal, achieved):
        velocity = observation[..., 2:4] if damping else 0.0
        return (gain * (goal - achieved) - damping * velocity).clamp(-1, 1)

    return TensorDictModule(act, ["observation", "desired_goal", "achieved_goal"], ["action"])


def check_stored_episodes(buffer):
    """Every stored row is one episode: no valid step past its done. Returns the lengths."""
    stored = buffer[:]
    mask = stored["collector", "mask"]
    lengths = mask.sum(-1)
    steps = torch.arange(mask.shape[1])
    assert torch.equal(mask, steps < lengths[:, None])
    done = stored["next", "done"].reshape(*mask.shape, -1).any(-1)
    assert bool(done[torch.arange(len(lengths)), lengths - 1].all())
    assert not bool((done & (steps < lengths[:, None] - 1)).any())
    return lengths


def check_relabelled_goals_stay_in_their_episode(buffer, lengths):
    """Tags the stored achieved goals (row, step), then samples: every relabelled goal is a
    later step of the transition's own episode, none from past its end."""
    stored = buffer.storage._storage
    rows, horizon = len(buffer), stored.shape[1]
    tags = torch.stack(
        torch.meshgrid(torch.arange(rows).float(), torch.arange(horizon).float(), indexing="ij"),
        -1,
    )
    valid = stored["collector", "mask"][:rows]
    stored["next", "achieved_goal"][:rows] = torch.where(valid[..., None], tags, -1.0)
    sampler = buffer.sampler
    sampler.her_ratio = 1.0
    batch = buffer.sample(4096)
    row, step = batch["index"].unbind(-1)
    goal = batch["desired_goal"]
    assert bool((step < lengths[row]).all())
    assert torch.equal(goal[:, 0], row.float())
    assert bool((goal[:, 1] >= step).all()) and bool((goal[:, 1] < lengths[row]).all())


def hgg_parts(env, reward_fn, *, reward_range, d_max, pool_size=50):
    observation_dim = env.observation_spec["observation"].shape[-1]
    goal_dim = env.observation_spec["desired_goal"].shape[-1]
    action_dim = env.action_spec.shape[-1]
    torch.manual_seed(0)
    ac = make_actor_critic(observation_dim, goal_dim, action_dim, hidden_sizes=(32,))
    loss = HERDDPGLoss(ac.actor, ac.critic, reward_range=reward_range)
    step = DDPGOptimizerStep(
        loss, obs_normalizer=ac.obs_normalizer, goal_normalizer=ac.goal_normalizer
    )
    pool = TrajectoryPool(pool_size, threshold=0.0)
    proposer = HGGGoalProposer(ac.actor, ac.critic, pool, d_max=d_max, reward_range=reward_range)
    env = TransformedEnv(env, HGGTransform(proposer, reward_fn))
    return env, loss, step, pool, proposer


def run_hgg(env, reward_fn, schedule, *, horizon, reward_range, d_max, policy, cycles=3):
    num_envs = env.batch_size.numel()
    env, loss, step, pool, proposer = hgg_parts(
        env, reward_fn, reward_range=reward_range, d_max=d_max
    )
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(
            reward_fn, prioritization="energy", energy_fn=TrajectoryEnergy(height_index=None)
        ),
        capacity=100,
        batch_size=32,
        horizon=horizon,
    )
    cycle = TrainingCycle(
        env,
        policy,
        buffer,
        step,
        episodes=num_envs,
        horizon=horizon,
        updates_per_episode=2,
        warmup_steps=0,
        schedule=schedule,
    )
    results = [cycle.run() for _ in range(cycles)]
    return results, buffer, loss, pool, proposer


@pytest.mark.parametrize("schedule", ["cycle", "episode"])
def test_hgg_on_the_point_env_terminating_on_success(schedule):
    env = make_point_env(num_envs=4, seed=0, terminate_on_success=True, goal_center=(0.25, 0.0))
    results, buffer, loss, pool, proposer = run_hgg(
        env,
        point_reward_fn(),
        schedule,
        horizon=20,
        reward_range=(-1.0, 0.0),
        d_max=2.0,
        policy=toward_goal(),
    )
    lengths = check_stored_episodes(buffer)
    assert bool((lengths < 20).any()) and len(buffer) == 12
    for result in results:
        assert result["episodes"].batch_size == (4, 20) and int(result["updates"]) == 8
    # Every episode was offered to the pool with its own length, as it ended.
    assert pool.offered == 12 and len(pool) == 12
    assert sorted(pool.trajectories()["length"].tolist()) == sorted(lengths.tolist())
    match = proposer.last_match
    assert bool((match["step"] <= pool.trajectories()["length"][match["trajectory"]]).all())
    check_relabelled_goals_stay_in_their_episode(buffer, lengths)


@pytest.fixture(scope="module")
def maze_reward_fn():
    return make_reward_fn(MAZE)


@pytest.mark.parametrize("schedule", ["cycle", "episode"])
def test_hgg_on_point_maze_that_ends_at_the_goal(schedule, maze_reward_fn):
    env = make_goal_env(
        MAZE,
        num_envs=4,
        seed=0,
        success_info_key="success",
        continuing_task=False,
        max_episode_steps=MAZE_HORIZON,
    )
    results, buffer, loss, pool, _ = run_hgg(
        env,
        maze_reward_fn,
        schedule,
        horizon=MAZE_HORIZON,
        reward_range=(0.0, 1.0),
        d_max=5.0,
        policy=toward_goal(gain=10.0, damping=2.0),
    )
    lengths = check_stored_episodes(buffer)
    assert bool((lengths < MAZE_HORIZON).any()), "no episode reached its goal"
    assert len(pool) > 0 and pool.offered == 12
    assert buffer.num_transitions == int(lengths.sum())
    assert all(bool(torch.isfinite(r["loss_value"])) for r in results)
    # No bootstrap past a terminal step: there the target is the reward itself.
    batch = buffer.sample(4096)
    terminal = batch["next", "terminated"].squeeze(-1)
    assert bool(terminal.any()) and not bool(terminal.all())
    target = loss.losses_and_grads(batch)["target_value"]
    assert torch.equal(target[terminal], batch["next", "reward"].squeeze(-1)[terminal])
    check_relabelled_goals_stay_in_their_episode(buffer, lengths)


def test_a_collectors_trajs_per_batch_batches_go_in_as_they_are():
    env = make_point_env(num_envs=3, seed=0, terminate_on_success=True, goal_center=(0.25, 0.0))
    collector = Collector(
        env,
        toward_goal(),
        frames_per_batch=30,
        total_frames=-1,
        trajs_per_batch=4,
        traj_format="padded",
        auto_register_policy_transforms=False,
    )
    buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), capacity=50, horizon=20)
    masks = []
    try:
        for _, batch in zip(range(3), collector, strict=False):
            assert batch.shape[0] == 4 and ("collector", "mask") in batch.keys(True)
            masks.append(batch["collector", "mask"].sum(-1))
            buffer.extend(batch)
    finally:
        collector.shutdown()
    lengths = check_stored_episodes(buffer)
    assert torch.equal(lengths, torch.cat(masks)) and bool((lengths < 20).any())
    check_relabelled_goals_stay_in_their_episode(buffer, lengths)


def test_relabelled_goals_terminate_where_they_are_reached():
    """An env that ends episodes on success flags terminated against its own goal: a
    relabelled goal reached mid-episode would bootstrap, the env's goal reached at the end
    would not (issue #42 review). With terminal_success_fn every sampled transition's flag
    is its own goal's."""
    from torchrl_hgg.envs.make import make_goal_env
    from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
    from torchrl_hgg.rewards import SuccessFromReward
    from torchrl_hgg.testing import POINT_GOAL_ID, point_reward_fn

    reward_fn = point_reward_fn()
    success = SuccessFromReward(reward_fn)
    env = make_goal_env(POINT_GOAL_ID, num_envs=4, seed=0, terminate_on_success=True)
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(reward_fn, her_ratio=0.8, terminal_success_fn=success),
        capacity=10,
        batch_size=512,
    )
    buffer.extend(env.rollout(20, break_when_any_done=False))
    batch = buffer.sample()
    reached = success(batch["next", "achieved_goal"], batch["desired_goal"])
    assert torch.equal(batch["next", "terminated"].squeeze(-1), reached)
    assert bool(reached.any()) and not bool(reached.all())
