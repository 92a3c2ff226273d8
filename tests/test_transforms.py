import contextlib

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import Compose, ParallelEnv, RenameTransform, SerialEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type, step_mdp

from torchrl_hgg.cycle import TrainingCycle
from torchrl_hgg.exploration import HERExploration
from torchrl_hgg.loss import HERDDPGLoss
from torchrl_hgg.networks import make_actor_critic
from torchrl_hgg.optimizer_step import DDPGOptimizerStep
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.proposer import HGGGoalProposer, TargetGoals
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
from torchrl_hgg.testing import make_point_env, point_reward_fn
from torchrl_hgg.transforms import HGGTransform, check_goal_proposals

STEPS = 20
REWARD_FN = point_reward_fn()


def zero_critic():
    return TensorDictModule(
        lambda o, g, a: torch.zeros(*o.shape[:-1], 1),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )


def greedy_actor():
    return TensorDictModule(
        lambda o, g: (g - o).clamp(-1, 1), ["observation", "desired_goal"], ["action"]
    )


def start_pool(pool_size=1000):
    """Trajectories creeping right from the point env's start; tag 100 * trajectory + step in y.

    The y tags stay below 1e-3 so every state lies within the env's success radius (0.1) of
    its start, yet each proposed goal names the trajectory and step it came from.
    """
    n = 4
    t = torch.arange(STEPS + 1.0)
    x = -0.5 + 0.001 * t[None].expand(n, -1)
    tag = 1e-7 * (100.0 * torch.arange(n)[:, None] + t[None])
    ag = torch.stack([x, tag], dim=-1)
    pool = TrajectoryPool(pool_size, threshold=0.0)
    pool.extend(ag, initial_observation=ag[:, 0])
    return pool


def make_transform(pool=None, **kwargs):
    proposer = HGGGoalProposer(
        greedy_actor(), zero_critic(), start_pool() if pool is None else pool, d_max=2.0
    )
    return HGGTransform(proposer, REWARD_FN, **kwargs)


def hgg_of(env):
    transform = env.transform
    return transform[-1] if isinstance(transform, Compose) else transform


def fixed_actions(batch_shape, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return 2 * torch.rand(STEPS, *batch_shape, 2, generator=gen) - 1


def rollout_with(env, actions):
    td = env.reset()
    steps = []
    for action in actions:
        td["action"] = action
        td = env.step(td)
        steps.append(td.clone())
        td = step_mdp(td)
    return torch.stack(steps, dim=-1)


def check_follows_exploration_goal(rollout, proposer):
    goal = rollout["desired_goal"]
    # One goal per episode: the one proposed at reset, for every step.
    assert torch.equal(goal, goal[..., :1, :].expand_as(goal))
    assert torch.equal(rollout["next", "desired_goal"], goal)
    assert torch.equal(goal[..., 0, :].reshape(-1, 2), proposer.last_match["exploration_goal"])
    reward = REWARD_FN(rollout["next", "achieved_goal"], goal)
    assert torch.equal(rollout["next", "reward"].squeeze(-1), reward)
    assert torch.equal(rollout["next", "is_success"], (reward == 0).float())


def test_reward_and_success_follow_the_exploration_goal():
    plain = make_point_env(seed=3)
    env = TransformedEnv(make_point_env(seed=3), make_transform())
    actions = 0.01 * fixed_actions(())  # stay near the start
    reference, rollout = rollout_with(plain, actions), rollout_with(env, actions)
    proposer = hgg_of(env).proposer
    check_follows_exploration_goal(rollout, proposer)
    # The target survives unchanged, and the env itself is untouched.
    assert torch.equal(rollout["target_goal"], reference["desired_goal"])
    assert torch.equal(rollout["next", "target_goal"], reference["next", "desired_goal"])
    assert torch.equal(rollout["next", "achieved_goal"], reference["next", "achieved_goal"])
    # Exploring toward the pool's goals succeeds where the far target fails.
    assert rollout["next", "is_success"].all() and not reference["next", "is_success"].any()
    # The tag in the goal's y names the matched trajectory and its last step.
    tag = round(float(rollout["desired_goal"][0, 1]) * 1e7)
    assert divmod(tag, 100) == (int(proposer.last_match["trajectory"][0]), STEPS)


def test_empty_pool_explores_the_targets():
    plain = make_point_env(num_envs=3, seed=4)
    env = TransformedEnv(make_point_env(num_envs=3, seed=4), make_transform(TrajectoryPool()))
    actions = fixed_actions((3,))
    reference, rollout = rollout_with(plain, actions), rollout_with(env, actions)
    for key in reference.keys(True, True):
        torch.testing.assert_close(rollout[key], reference[key], rtol=0, atol=0)


@pytest.mark.parametrize("num_envs", [1, 3])
def test_disabled_is_identical_to_the_plain_env(num_envs):
    plain = make_point_env(num_envs=num_envs, seed=5)
    env = TransformedEnv(make_point_env(num_envs=num_envs, seed=5), make_transform(enabled=False))
    actions = fixed_actions(plain.batch_size)
    reference, rollout = rollout_with(plain, actions), rollout_with(env, actions)
    assert set(rollout.keys(True, True)) - set(reference.keys(True, True)) == {
        "target_goal",
        ("next", "target_goal"),
        "target_reward",
        ("next", "target_reward"),
    }
    for key in reference.keys(True, True):
        torch.testing.assert_close(rollout[key], reference[key], rtol=0, atol=0)
    assert torch.equal(rollout["target_goal"], rollout["desired_goal"])
    assert torch.equal(rollout["next", "target_reward"], rollout["next", "reward"])
    assert hgg_of(env).proposer.last_match is None


def batched_envs():
    return {
        "vector": lambda: make_point_env(num_envs=3, seed=0),
        "serial": lambda: SerialEnv(2, make_point_env),
        "parallel": lambda: ParallelEnv(2, make_point_env, mp_start_method="fork"),
    }


@pytest.mark.parametrize("kind", ["single", "vector", "serial", "parallel"])
def test_check_env_specs_and_batched_rollouts(kind):
    base = make_point_env(seed=0) if kind == "single" else batched_envs()[kind]()
    env = TransformedEnv(base, make_transform())
    try:
        check_env_specs(env, seed=0)
        assert "target_goal" in env.observation_spec.keys()
        rollout = env.rollout(5, greedy_actor(), break_when_any_done=False)
        check_follows_exploration_goal(rollout, hgg_of(env).proposer)
        assert torch.equal(rollout["target_goal"], rollout["next", "target_goal"])
    finally:
        env.close()


def test_partial_reset_only_queries_the_reset_envs():
    env = TransformedEnv(make_point_env(num_envs=3, seed=6), make_transform())
    proposer = hgg_of(env).proposer
    td = env.rollout(5, greedy_actor(), break_when_any_done=False)[..., -1]
    td = step_mdp(td)
    before = td.clone()
    # New trajectories change the matching, so kept and re-drawn goals are told apart.
    proposer.pool.extend(
        torch.stack([torch.linspace(-0.45, 0.45, STEPS + 1), torch.zeros(STEPS + 1)], -1)[None],
        initial_observation=torch.tensor([[-0.5, 0.0]]),
    )
    td["_reset"] = torch.tensor([[True], [False], [True]])
    td = env.reset(td)
    assert proposer.last_match.batch_size == (2,)
    assert torch.equal(td["desired_goal"][1], before["desired_goal"][1])
    assert torch.equal(td["target_goal"][1], before["target_goal"][1])
    assert torch.equal(td["desired_goal"][[0, 2]], proposer.last_match["exploration_goal"])
    assert not torch.equal(td["desired_goal"][[0, 2]], before["desired_goal"][[0, 2]])
    # The untouched env keeps exploring toward its old goal.
    td["action"] = torch.zeros(3, 2)
    td = env.step(td)
    assert torch.equal(td["next", "desired_goal"][1], before["desired_goal"][1])


def test_state_dict_round_trip():
    gen = torch.Generator().manual_seed(7)
    proposer = HGGGoalProposer(
        greedy_actor(), zero_critic(), start_pool(), d_max=2.0, goal_noise_std=0.1, generator=gen
    )
    transform = HGGTransform(proposer, REWARD_FN, enabled=False)
    env = TransformedEnv(make_point_env(seed=0), transform)
    state = env.state_dict()
    fresh_gen = torch.Generator().manual_seed(123)
    fresh = HGGTransform(
        HGGGoalProposer(
            greedy_actor(),
            zero_critic(),
            TrajectoryPool(),
            d_max=2.0,
            goal_noise_std=0.1,
            generator=fresh_gen,
        ),
        REWARD_FN,
    )
    restored = TransformedEnv(make_point_env(seed=0), fresh)
    restored.load_state_dict(state)
    assert fresh.enabled is False
    torch.testing.assert_close(
        fresh.proposer.pool.trajectories().to_dict(), proposer.pool.trajectories().to_dict()
    )
    # Same pool, same noise stream: the same proposals.
    initial, goal = torch.full((2, 2), -0.5), torch.full((2, 2), 0.5)
    assert torch.equal(fresh.proposer.propose(initial, goal), proposer.propose(initial, goal))
    # A plain round trip through torch.save.
    buffer = __import__("io").BytesIO()
    torch.save(transform.state_dict(), buffer)
    buffer.seek(0)
    other = make_transform(TrajectoryPool())
    other.load_state_dict(torch.load(buffer, weights_only=True))
    assert len(other.proposer.pool) == len(proposer.pool)


def test_validation():
    proposer = make_transform().proposer
    with pytest.raises(ValueError, match="reward_fn must be callable, got 3"):
        HGGTransform(proposer, 3)
    with pytest.raises(ValueError, match="propose"):
        HGGTransform(object(), REWARD_FN)
    with pytest.raises(ValueError, match="enabled must be a bool, got 'yes'"):
        HGGTransform(proposer, REWARD_FN, enabled="yes")


def test_custom_keys():
    env = make_point_env(seed=0)
    env = TransformedEnv(
        env,
        make_transform(target_goal_key=("hgg", "target")),
    )
    check_env_specs(env, seed=0)
    td = env.reset()
    assert isinstance(td["hgg"], TensorDict)
    assert not torch.equal(td["hgg", "target"], td["desired_goal"])


def test_hgg_learns_the_far_point_goal():
    """DDPG + HER exploring toward HGG's goals reaches the far targets of PointGoalEnv."""
    torch.manual_seed(0)
    envs = 10
    env = make_point_env(num_envs=envs, seed=0)
    test_env = make_point_env(num_envs=100, seed=1)
    nets = make_actor_critic(2, 2, 2, hidden_sizes=(64, 64, 64))
    updater = DDPGOptimizerStep(
        HERDDPGLoss(nets.actor, nets.critic),
        obs_normalizer=nets.obs_normalizer,
        goal_normalizer=nets.goal_normalizer,
    )
    sampler = HERSampler(point_reward_fn())
    buffer = TrajectoryReplayBuffer(sampler=sampler, capacity=10_000, batch_size=256)
    buffer.set_rng(torch.Generator().manual_seed(0))
    pool = TrajectoryPool(200)
    proposer = HGGGoalProposer(
        nets.actor,
        nets.critic,
        pool,
        d_max=1.2,
        goal_noise_std=0.05,
        generator=torch.Generator().manual_seed(0),
    )
    env.append_transform(HGGTransform(proposer, point_reward_fn()))
    explore = TensorDictSequential(nets.actor, HERExploration(nets.actor))
    cycle = TrainingCycle(
        env,
        explore,
        buffer,
        updater,
        episodes=envs,
        horizon=20,
        updates_per_episode=10,
        warmup_steps=0,
        normalizer_data="rollout",
    )
    success, goal_distance = [], []
    for index in range(40):
        episodes = cycle.run()["episodes"]
        goal_distance.append(
            float((episodes["desired_goal"] - episodes["target_goal"]).norm(dim=-1).mean())
        )
        if index % 5 == 4:
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                test = test_env.rollout(20, nets.actor, break_when_any_done=False)
            success.append(float(test["next", "is_success"][:, -1].float().mean()))
            if success[-1] >= 0.9:
                break
    assert success[0] < 0.9, success  # learnt, not given
    assert success[-1] >= 0.9, success
    # The exploration goals started between start and target, then closed in on the targets.
    assert max(goal_distance[1:5]) > 0.2 and goal_distance[-1] < 0.15, goal_distance


def test_target_goals_behind_the_transform_is_plain_her():
    from torchrl_hgg.proposer import TargetGoals

    env = TransformedEnv(make_point_env(num_envs=3, seed=0), HGGTransform(TargetGoals(), REWARD_FN))
    plain = make_point_env(num_envs=3, seed=0)
    rollout, reference = (
        e.rollout(20, greedy_actor(), break_when_any_done=False) for e in (env, plain)
    )
    assert torch.equal(rollout["desired_goal"], rollout["target_goal"])
    assert torch.equal(rollout["next", "reward"], reference["next", "reward"])
    assert torch.equal(rollout["desired_goal"], reference["desired_goal"])


def test_one_transform_per_proposer():
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), TrajectoryPool(), d_max=2.0)
    first = HGGTransform(proposer, REWARD_FN)
    with pytest.raises(ValueError, match="already serves another HGGTransform"):
        HGGTransform(proposer, REWARD_FN)
    del first  # a transform that is gone no longer holds its proposer
    env = SerialEnv(2, lambda: TransformedEnv(make_point_env(), HGGTransform(proposer, REWARD_FN)))
    with pytest.raises(ValueError, match="already serves another HGGTransform"):
        env.reset()


def _env_with_its_own_transform():
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), TrajectoryPool(), d_max=2.0)
    return TransformedEnv(make_point_env(), HGGTransform(proposer, REWARD_FN))


def test_transform_inside_parallel_workers_is_refused(capfd):
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), TrajectoryPool(), d_max=2.0)
    transform = HGGTransform(proposer, REWARD_FN)
    # What a worker process sees: a copy made in another process.
    transform._owner_pid = -1
    env = TransformedEnv(make_point_env(seed=0), transform)
    with pytest.raises(RuntimeError, match="running in a worker process"):
        env.reset()
    env = ParallelEnv(2, _env_with_its_own_transform, mp_start_method="fork")
    with pytest.raises(RuntimeError):  # TorchRL reports a dead worker; the worker says why
        env.reset()
    assert "HGGTransform is running in a worker process" in capfd.readouterr().err
    with contextlib.suppress(RuntimeError):  # closing reports the failed workers again
        env.close(raise_if_closed=False)


def test_pool_is_fed_as_episodes_end_so_a_collectors_next_reset_uses_them():
    from torchrl.collectors import Collector

    pool = TrajectoryPool(100)
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), pool, d_max=2.0)
    env = TransformedEnv(make_point_env(num_envs=3, seed=0), HGGTransform(proposer, REWARD_FN))
    # 30 frames per env and batch: the collector resets envs mid-batch and between batches.
    collector = Collector(
        env,
        greedy_actor(),
        frames_per_batch=90,
        total_frames=180,
        auto_register_policy_transforms=False,
    )
    batches = [batch.clone() for batch in collector]
    collector.shutdown()
    first, second = batches
    assert pool.offered == 9  # 60 frames per env: each env ended three 20-step episodes
    # Episodes started after the first ones ended explore toward matched goals, not targets.
    assert torch.equal(first["desired_goal"][:, 0], first["target_goal"][:, 0])
    assert not torch.equal(first["desired_goal"][:, 25], first["target_goal"][:, 25])
    assert not torch.equal(second["desired_goal"], second["target_goal"])


def test_pool_feeding_follows_partial_steps():
    pool = TrajectoryPool(100, threshold=0.0)
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), pool, d_max=2.0)
    env = TransformedEnv(make_point_env(num_envs=2, seed=0), HGGTransform(proposer, REWARD_FN))
    td = env.reset()
    start = td["achieved_goal"].clone()
    for steps_of_env in (0, 1):  # env 0's whole episode, then env 1's
        for _ in range(20):
            td["action"] = torch.ones(2, 2)
            td["_step"] = torch.tensor([steps_of_env == 0, steps_of_env == 1])
            td = env.step_mdp(env.step(td))
        assert len(pool) == steps_of_env + 1
    goals = pool.trajectories()["achieved_goals"]
    assert goals.shape == (2, 21, 2) and torch.equal(goals[:, 0], start)
    # Each trajectory moved only while its own env stepped: 0.1 along (1, 1) per step (before
    # the box clips it), so env 1 did not drift while env 0 ran its episode.
    assert torch.allclose(goals[:, 5], start + 0.5)


def _self_resetting_vector_env():
    import gymnasium as gym
    from torchrl.envs import GymWrapper

    vector = gym.vector.SyncVectorEnv(
        [lambda: gym.make("torchrl_hgg/PointGoal-v0")] * 2,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    return GymWrapper(vector)


def test_envs_that_replace_terminal_observations_are_refused():
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), TrajectoryPool(), d_max=2.0)
    env = TransformedEnv(_self_resetting_vector_env(), HGGTransform(proposer, REWARD_FN))
    with pytest.raises(ValueError, match="autoreset_mode=SAME_STEP, which replaces the last"):
        env.reset()


def test_the_targets_reward_is_kept_beside_the_exploration_reward():
    plain = make_point_env(num_envs=3, seed=0)
    env = TransformedEnv(make_point_env(num_envs=3, seed=0), make_transform(start_pool()))
    actions = fixed_actions(plain.batch_size)
    reference, rollout = rollout_with(plain, actions), rollout_with(env, actions)
    assert not torch.equal(rollout["desired_goal"], rollout["target_goal"])
    # The env's own reward (against the target) survives...
    assert torch.equal(rollout["next", "target_reward"], reference["next", "reward"])
    # ...while the reward the agent learns from is against the exploration goal.
    expected = REWARD_FN(rollout["next", "achieved_goal"], rollout["desired_goal"])
    assert torch.equal(rollout["next", "reward"].squeeze(-1), expected)


def test_an_env_without_goal_keys_is_refused_on_first_use():
    env = TransformedEnv(
        make_point_env(num_envs=2, seed=0),
        RenameTransform(["desired_goal"], ["goal"], create_copy=False),
    )
    env.append_transform(HGGTransform(TargetGoals(), point_reward_fn()))
    with pytest.raises(ValueError, match=r"observations lack 'desired_goal' \(they are: .*'goal'"):
        env.reset()


def test_a_reward_function_of_the_wrong_shape_is_named():
    env = TransformedEnv(
        make_point_env(num_envs=2, seed=0),
        HGGTransform(TargetGoals(), lambda achieved, goal: torch.zeros(3)),
    )
    # The contract check at the first reset names it, before any step.
    with pytest.raises(
        ValueError, match=r"reward_fn\(achieved_goal, desired_goal\) is not a vectorised"
    ):
        env.rollout(2)


def test_a_proposer_of_another_goal_dimension_is_named():
    class ThreeDimensional:
        def propose(self, initial_achieved_goal, desired_goal):
            return torch.zeros(desired_goal.shape[0], 3)

    env = TransformedEnv(
        make_point_env(num_envs=2, seed=0), HGGTransform(ThreeDimensional(), point_reward_fn())
    )
    with pytest.raises(
        ValueError, match=r"ThreeDimensional.propose returned goals of shape \(2, 3\)"
    ):
        env.reset()


def reward_zero_one(achieved_goal, desired_goal):
    """The point env's reward in the {0, 1} convention: 1 at the goal, 0 away from it."""
    return 1.0 - (-REWARD_FN(achieved_goal, desired_goal))


@pytest.mark.parametrize("reward_fn", [REWARD_FN, reward_zero_one], ids=["-1/0", "0/1"])
def test_success_is_the_success_test_under_both_reward_conventions(reward_fn):
    """Issue #42, finding 1: success comes from the env's success test, never ``reward == 0``."""
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), start_pool(), d_max=2.0)
    env = TransformedEnv(make_point_env(num_envs=3, seed=3), HGGTransform(proposer, reward_fn))
    rollout = rollout_with(env, 0.3 * fixed_actions((3,)))
    reached = (rollout["next", "achieved_goal"] - rollout["desired_goal"]).norm(dim=-1) <= 0.1
    assert reached.any() and not reached.all()
    assert torch.equal(rollout["next", "is_success"].bool(), reached)
    assert torch.equal(
        rollout["next", "reward"].squeeze(-1),
        reward_fn(rollout["next", "achieved_goal"], rollout["desired_goal"]),
    )


def test_a_success_fn_of_its_own_recomputes_success():
    """Issue #42, finding 1: a given ``success_fn`` is what success is recomputed with."""
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), start_pool(), d_max=2.0)

    def success_fn(achieved_goal, desired_goal):
        return (achieved_goal - desired_goal).norm(dim=-1) <= 0.3

    transform = HGGTransform(proposer, REWARD_FN, success_fn=success_fn)
    env = TransformedEnv(make_point_env(num_envs=3, seed=3), transform)
    rollout = rollout_with(env, 0.3 * fixed_actions((3,)))
    expected = success_fn(rollout["next", "achieved_goal"], rollout["desired_goal"])
    assert torch.equal(rollout["next", "is_success"].bool(), expected)
    with pytest.raises(ValueError, match="success_fn must be callable or None .*, got 1"):
        HGGTransform(TargetGoals(), REWARD_FN, success_fn=1)


class CountingStep:
    def update(self, batch):
        return TensorDict(loss_actor=torch.tensor(0.0), loss_value=torch.tensor(0.0))

    def update_target(self):
        pass

    def update_normalizers(self, transitions):
        pass


def training_cycle(env, episodes=2):
    buffer = TrajectoryReplayBuffer(sampler=HERSampler(REWARD_FN), capacity=10, batch_size=8)
    return TrainingCycle(
        env,
        greedy_actor(),
        buffer,
        CountingStep(),
        episodes=episodes,
        horizon=STEPS,
        updates_per_episode=1,
        warmup_steps=0,
    )


def hgg_proposer():
    return HGGGoalProposer(greedy_actor(), zero_critic(), TrajectoryPool(), d_max=2.0)


def test_a_dropped_append_transform_is_refused():
    """Issue #42, finding 2: ``env.append_transform(t)`` on a SerialEnv returns a new env and
    leaves ``env`` plain; training ``env`` would silently run plain HER."""
    proposer = hgg_proposer()
    env = SerialEnv(2, make_point_env)
    env.append_transform(HGGTransform(proposer, REWARD_FN))
    with pytest.raises(ValueError, match=r"env = env.append_transform\(t\)"):
        training_cycle(env)
    with pytest.raises(ValueError, match="was appended over this env but is not part of it"):
        check_goal_proposals(env)
    # Kept, the same proposer serves; nothing else the process holds raises.
    env = env.append_transform(HGGTransform(proposer, REWARD_FN))
    eval_env = make_point_env(num_envs=2, seed=1)
    other = TransformedEnv(make_point_env(num_envs=2), HGGTransform(hgg_proposer(), REWARD_FN))
    other.reset()
    training_cycle(env).run()
    check_goal_proposals(eval_env)
    check_goal_proposals(other)
    training_cycle(make_point_env(num_envs=2)).run()  # plain HER beside them
    assert len(proposer.pool) == 2


def test_the_readme_and_the_example_keep_what_append_transform_returns():
    """Issue #42, finding 2: the documented code does not write the pitfall."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in ("README.md", "examples/ddpg_hgg.py", "notebooks/quickstart.ipynb"):
        for line in (root / path).read_text().splitlines():
            if "append_transform(HGGTransform" in line:
                assert "env = env.append_transform(" in line, (path, line)


def test_clone_is_an_eval_copy_that_leaves_the_original_alone():
    """Issue #42, finding 3: a clone shares no proposer, pool or episode records."""
    pool = TrajectoryPool(100, threshold=0.0)
    proposer = HGGGoalProposer(greedy_actor(), zero_critic(), pool, d_max=2.0)
    transform = HGGTransform(proposer, REWARD_FN)
    train_env = TransformedEnv(make_point_env(num_envs=2, seed=0), transform)
    td = train_env.reset()
    for _ in range(5):  # half-way through the training episodes
        td["action"] = torch.full((2, 2), 0.5)
        td = train_env.step_mdp(train_env.step(td))
    match, recorded = proposer.last_match, transform._episode_goals.clone()
    copy = transform.clone()
    eval_env = TransformedEnv(make_point_env(num_envs=2, seed=1), copy)
    plain = make_point_env(num_envs=2, seed=1)
    actions = fixed_actions((2,))
    rollout, reference = rollout_with(eval_env, actions), rollout_with(plain, actions)
    # The eval env explores its own goals, as the plain env, with the same specs as training.
    assert torch.equal(rollout["desired_goal"], reference["desired_goal"])
    assert torch.equal(rollout["target_goal"], rollout["desired_goal"])
    assert torch.equal(rollout["next", "reward"], reference["next", "reward"])
    assert set(eval_env.observation_spec.keys(True)) == set(train_env.observation_spec.keys(True))
    # Its 20-step episodes ended: none reached the pool, the original's records are intact.
    assert proposer.last_match is match and len(pool) == 0
    assert torch.equal(transform._episode_goals, recorded)
    assert copy.proposer is not proposer and not copy.enabled
    for _ in range(15):
        td["action"] = torch.full((2, 2), 0.5)
        td = train_env.step_mdp(train_env.step(td))
    assert len(pool) == 2
    assert torch.allclose(pool.trajectories()["achieved_goals"][:, 1], recorded[:, 0] + 0.05)


def test_transforms_after_the_transform_see_its_specs():
    """Issue #42, finding 3: TorchRL clones the transforms before a later one to build that
    one's parent env; with copies there, the original still explores toward proposals."""
    from torchrl.envs import RewardSum

    transform = make_transform()
    env = TransformedEnv(make_point_env(num_envs=2, seed=0), transform)
    env.append_transform(RewardSum(in_keys=["reward"]))
    check_env_specs(env, seed=0)
    rollout = env.rollout(5, greedy_actor(), break_when_any_done=False)
    check_follows_exploration_goal(rollout, transform.proposer)
    assert "episode_reward" in rollout["next"].keys()


def test_a_copy_left_in_place_of_its_dropped_original_is_refused():
    """Issue #42, findings 2 and 3: wrapping an env that has an HGGTransform copies it (TorchRL
    unwraps nested TransformedEnvs) and drops the original: that env would run plain HER."""
    from torchrl.envs import StepCounter

    env = TransformedEnv(SerialEnv(2, make_point_env), HGGTransform(hgg_proposer(), REWARD_FN))
    env = TransformedEnv(env, StepCounter())
    with pytest.raises(ValueError, match="copy of an HGGTransform whose original is part of no"):
        env.reset()
    with pytest.raises(ValueError, match="env.transform\\[0\\] is a copy of an HGGTransform"):
        check_goal_proposals(env)


def test_one_transform_per_sub_env_is_refused():
    """Issue #42, finding 4: an HGGTransform (and proposer) per sub-env of a SerialEnv matches
    each env alone (K = 1)."""

    def sub_env():
        return TransformedEnv(make_point_env(), HGGTransform(hgg_proposer(), REWARD_FN))

    env = SerialEnv(2, sub_env)
    check_env_specs(env, seed=0)  # TorchRL's own check is satisfied
    message = r"env.sub_env\[0\].transform\[1\] is an HGGTransform inside a sub-env"
    with pytest.raises(ValueError, match=message):
        check_goal_proposals(env)
    with pytest.raises(ValueError, match=message):
        training_cycle(SerialEnv(2, sub_env))
    outer = TransformedEnv(SerialEnv(2, sub_env), HGGTransform(hgg_proposer(), REWARD_FN))
    with pytest.raises(ValueError, match="inside a sub-env"):
        outer.reset()
    # Plain-HER transforms in sub-envs (TargetGoals) match nothing: allowed.
    check_goal_proposals(
        SerialEnv(
            2, lambda: TransformedEnv(make_point_env(), HGGTransform(TargetGoals(), REWARD_FN))
        )
    )


@pytest.mark.parametrize("kind", ["serial", "vector"])
def test_envs_waiting_out_a_partial_step_keep_their_target(kind):
    """Issue #42, finding 5: with a "_step" mask (schedule="episode"), the envs that wait keep
    their own goal as target_goal, and the env's reward; the stepping env is scored as ever."""
    base = SerialEnv(3, make_point_env) if kind == "serial" else make_point_env(num_envs=3)
    env = TransformedEnv(base, make_transform())
    env.set_seed(0)
    td = env.reset()
    targets = td["target_goal"].clone()
    assert not torch.equal(td["desired_goal"], targets)
    for index in range(3):  # as TrainingCycle's "episode" schedule: one env at a time
        stepping = torch.zeros(3, dtype=torch.bool)
        stepping[index] = True
        for _ in range(3):
            td["action"] = torch.full((3, 2), 0.3)
            td["_step"] = stepping
            td = env.step(td)
            td.pop("_step")
            nxt = td["next"]
            assert torch.equal(nxt["target_goal"], targets)
            assert torch.equal(nxt["desired_goal"], td["desired_goal"])
            achieved = nxt["achieved_goal"][index]
            assert nxt["reward"][index] == REWARD_FN(achieved, td["desired_goal"][index])
            assert nxt["target_reward"][index] == REWARD_FN(achieved, targets[index])
            assert (nxt["reward"][~stepping] == 0).all()
            assert (nxt["target_reward"][~stepping] == 0).all()
            td = env.step_mdp(td)
    env.close()
