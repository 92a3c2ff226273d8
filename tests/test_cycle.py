"""TrainingCycle: what each schedule explores with, when it learns, what it stores and feeds."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.envs import TransformedEnv

from torchrl_hgg.cycle import TrainingCycle
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.proposer import HGGGoalProposer
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
from torchrl_hgg.testing import make_point_env, point_reward_fn
from torchrl_hgg.transforms import HGGTransform

HORIZON = 20


class CountingStep:
    """An optimisation step that only counts what it is asked to do."""

    def __init__(self):
        self.updates = 0
        self.target_updates = 0
        self.normalizer_rows = []

    def update(self, batch):
        self.updates += 1
        return TensorDict(loss_actor=torch.tensor(1.0), loss_value=torch.tensor(2.0))

    def update_target(self):
        self.target_updates += 1

    def update_normalizers(self, transitions):
        self.normalizer_rows.append(transitions["observation"].shape[0])


class VersionedPolicy(TensorDictModuleBase):
    """Acts toward the goal and writes the optimisation step's update count into each step."""

    in_keys = ["observation", "desired_goal"]
    out_keys = ["action", "policy_version"]

    def __init__(self, step):
        super().__init__()
        self.step = step

    def forward(self, td):
        td["action"] = (td["desired_goal"] - td["observation"]).clamp(-1, 1)
        td["policy_version"] = torch.full(td.batch_size, float(self.step.updates))
        return td


def make_cycle(
    schedule,
    *,
    episodes=4,
    num_envs=None,
    warmup_steps=0,
    env=None,
    policy=None,
    **kwargs,
):
    step = CountingStep()
    env = env or make_point_env(num_envs=num_envs or episodes, seed=0)
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(point_reward_fn()), capacity=100, batch_size=8
    )
    cycle = TrainingCycle(
        env,
        policy or VersionedPolicy(step),
        buffer,
        step,
        episodes=episodes,
        horizon=HORIZON,
        updates_per_episode=3,
        warmup_steps=warmup_steps,
        schedule=schedule,
        **kwargs,
    )
    return cycle, step, buffer


def test_episode_schedule_trains_between_episodes():
    cycle, step, buffer = make_cycle("episode")
    result = cycle.run()
    versions = result["episodes"]["policy_version"]
    # Episode i is collected after the 3 updates of each earlier episode.
    assert versions.tolist() == [[3.0 * i] * HORIZON for i in range(4)]
    assert step.updates == 12 and step.target_updates == 4 and int(result["updates"]) == 12
    assert len(buffer) == 4 and step.normalizer_rows == [8] * 4


def test_cycle_schedule_trains_after_the_batch():
    cycle, step, _ = make_cycle("cycle")
    versions = cycle.run()["episodes"]["policy_version"]
    assert bool((versions == 0).all())
    assert step.updates == 12 and step.target_updates == 4
    cycle, step, _ = make_cycle("cycle", num_envs=2)
    versions = cycle.run()["episodes"]["policy_version"]
    assert versions[:, 0].tolist() == [0.0, 0.0, 6.0, 6.0]


def test_episode_schedule_runs_each_env_from_its_own_reset():
    env = make_point_env(num_envs=4, seed=3)
    reset = make_point_env(num_envs=4, seed=3).reset()
    cycle, _, _ = make_cycle("episode", env=env)
    episodes = cycle.run()["episodes"]
    first = episodes[:, 0]
    assert torch.equal(first["observation"], reset["observation"])
    assert torch.equal(first["desired_goal"], reset["desired_goal"])
    # Each step starts where the previous one ended: no env moved while another stepped.
    assert torch.equal(episodes["observation"][:, 1:], episodes["next", "observation"][:, :-1])
    assert bool((episodes["next", "observation"][:, -1] != first["observation"]).any(-1).all())
    assert (
        episodes["next", "truncated"][:, -1].all()
        and not episodes["next", "truncated"][:, :-1].any()
    )


def test_warmup_uses_random_actions_and_no_updates():
    # 4 episodes of 20 steps; updates once the buffer holds 60 transitions (3 episodes).
    toward_goal = TensorDictModule(
        lambda o, g: (g - o).clamp(-1, 1), ["observation", "desired_goal"], ["action"]
    )
    cycle, step, _ = make_cycle("episode", warmup_steps=60, policy=toward_goal)
    episodes = cycle.run()["episodes"]
    assert step.updates == 6 and step.target_updates == 2
    goal_directed = (episodes["desired_goal"] - episodes["observation"]).clamp(-1, 1)
    assert not torch.allclose(episodes["action"][0], goal_directed[0])
    assert torch.allclose(episodes["action"][3], goal_directed[3])


class RecordingProposer:
    """Records the targets of each proposal call and proposes them back unchanged."""

    def __init__(self):
        self.calls = []

    def propose(self, initial_achieved_goal, desired_goal):
        self.calls.append(desired_goal.shape[0])
        return desired_goal.clone()


@pytest.mark.parametrize("schedule,num_envs,calls", [("episode", 4, [4]), ("cycle", 2, [2, 2])])
def test_one_matching_per_reset_batch(schedule, num_envs, calls):
    proposer = RecordingProposer()
    env = TransformedEnv(
        make_point_env(num_envs=num_envs, seed=0), HGGTransform(proposer, point_reward_fn())
    )
    cycle, _, _ = make_cycle(schedule, env=env, num_envs=num_envs)
    cycle.run()
    assert proposer.calls == calls


def test_episode_schedule_matches_distinct_trajectories_from_the_fed_pool():
    actor = TensorDictModule(
        lambda o, g: (g - o).clamp(-1, 1), ["observation", "desired_goal"], ["action"]
    )
    critic = TensorDictModule(
        lambda o, g, a: torch.zeros(*o.shape[:-1], 1),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    pool = TrajectoryPool(pool_size=4, threshold=0.01)  # full: no padding, capacity 1 each
    proposer = HGGGoalProposer(actor, critic, pool, d_max=2.0)
    env = TransformedEnv(
        make_point_env(num_envs=4, seed=0), HGGTransform(proposer, point_reward_fn())
    )
    cycle, _, _ = make_cycle("episode", env=env)
    first = cycle.run()["episodes"]
    # The transform fed the pool with each episode as it ended, in env order.
    assert len(pool) == 4 and proposer.last_match is None  # empty pool at the first reset
    stored = pool.trajectories()["achieved_goals"]
    assert torch.equal(stored[:, 0], first["achieved_goal"][:, 0])
    assert torch.equal(stored[:, -1], first["next", "achieved_goal"][:, -1])
    assert torch.equal(first["desired_goal"], first["target_goal"])
    second = cycle.run()["episodes"]
    match = proposer.last_match
    assert match.batch_size == torch.Size([4])
    assert len(set(match["trajectory"].tolist())) == 4  # one K-target matching
    assert torch.equal(second["desired_goal"][:, 0], match["exploration_goal"])


def test_normalizers_with_next_observation():
    cycle, step, _ = make_cycle("episode", normalize_next_observation=True)
    cycle.run()
    assert step.normalizer_rows == [16] * 4
    cycle, step, _ = make_cycle("cycle", normalizer_data="rollout")
    cycle.run()
    assert step.normalizer_rows == [4 * HORIZON]


def test_phase_timings():
    cycle, _, _ = make_cycle("episode")
    cycle.run()
    assert set(cycle.timings) == {"rollout", "store", "normalizers", "sample", "updates"}
    assert all(seconds >= 0 for seconds in cycle.timings.values())


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(schedule="batched"), "Unknown schedule 'batched'; allowed: 'cycle', 'episode'"),
        (dict(schedule="episode", num_envs=2), r"env must have batch size \[4\], got \[2\]"),
        (dict(schedule="cycle", num_envs=3), "the env's batch \\(3 envs\\) must divide episodes=4"),
        (dict(normalizer_data="all"), "Unknown normalizer_data 'all'"),
        (dict(warmup_steps=-1), "warmup_steps must be an integer >= 0, got -1"),
        (dict(normalize_next_observation="yes"), "normalize_next_observation must be a bool"),
    ],
)
def test_bad_arguments(kwargs, message):
    schedule = kwargs.pop("schedule", "cycle")
    with pytest.raises(ValueError, match=message):
        make_cycle(schedule, **kwargs)


def test_optimizer_step_contract():
    env = make_point_env(num_envs=2, seed=0)
    buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), capacity=10)
    with pytest.raises(ValueError, match="optimizer_step must have an update_target\\(\\) method"):
        TrainingCycle(
            env,
            VersionedPolicy(CountingStep()),
            buffer,
            object.__new__(type("S", (), {"update": lambda s, b: None})),
            episodes=2,
        )


def wrapped_vector_env(autoreset_mode: str):
    """Four point envs in a plain gymnasium SyncVectorEnv, wrapped by TorchRL's GymWrapper."""
    import gymnasium as gym
    from torchrl.envs import GymWrapper

    vector = gym.vector.SyncVectorEnv(
        [lambda: gym.make("torchrl_hgg/PointGoal-v0")] * 4,
        autoreset_mode=gym.vector.AutoresetMode[autoreset_mode],
    )
    return GymWrapper(vector)


def test_env_that_replaces_terminal_observations_is_refused():
    with pytest.raises(ValueError, match="autoreset_mode=SAME_STEP"):
        make_cycle("cycle", env=wrapped_vector_env("SAME_STEP"))


@pytest.mark.parametrize("schedule", ["cycle", "episode"])
def test_a_horizon_other_than_the_time_limit_is_refused_up_front(schedule):
    """The point env's time limit is 20 steps. 10-step episodes never end for the env, so
    the transform would offer the HGG pool nothing and HGG would silently be HER (issue
    #42: the proposer only warned after 10 cycles); 30 would run into the env's reset."""
    pool = TrajectoryPool(pool_size=100, threshold=0.0)
    proposer = HGGGoalProposer(
        TensorDictModule(
            lambda o, g: (g - o).clamp(-1, 1), ["observation", "desired_goal"], ["action"]
        ),
        TensorDictModule(
            lambda o, g, a: torch.zeros(*o.shape[:-1], 1),
            ["observation", "desired_goal", "action"],
            ["state_action_value"],
        ),
        pool,
        d_max=2.0,
    )
    env = TransformedEnv(
        make_point_env(num_envs=4, seed=0), HGGTransform(proposer, point_reward_fn())
    )
    step = CountingStep()
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(point_reward_fn()), capacity=100, batch_size=8
    )
    for horizon in (10, 30):
        with pytest.raises(
            ValueError, match=f"horizon={horizon} but the env ends its episodes after 20"
        ):
            TrainingCycle(
                env,
                VersionedPolicy(step),
                buffer,
                step,
                episodes=4,
                horizon=horizon,
                warmup_steps=0,
                updates_per_episode=1,
                schedule=schedule,
            )


def test_episode_schedule_needs_partial_steps_and_a_batch():
    with pytest.raises(ValueError, match="needs an env that honours TorchRL's partial steps"):
        make_cycle("episode", env=wrapped_vector_env("DISABLED"))
    with pytest.raises(ValueError, match="give it a batched env"):
        make_cycle("episode", episodes=1, env=make_point_env(seed=0))


# Episodes that end early: the point env terminating on success.


def terminating_env(num_envs=4, seed=0):
    # A goal ~0.75 away: moving toward it reaches it in 18 to 20 steps, or not at all.
    return make_point_env(
        num_envs=num_envs, seed=seed, terminate_on_success=True, goal_center=(0.25, 0.0)
    )


def check_whole_padded_episodes(episodes):
    """One episode per row, stopped at its first done, zero after it; returns the lengths."""
    mask = episodes["collector", "mask"]
    lengths = mask.sum(-1)
    assert torch.equal(mask, torch.arange(episodes.shape[1]) < lengths[:, None])
    done = episodes["next", "done"].squeeze(-1)
    rows = torch.arange(episodes.shape[0])
    assert bool(done[rows, lengths - 1].all())
    assert not bool((done & (torch.arange(episodes.shape[1]) < lengths[:, None] - 1)).any())
    short = lengths < episodes.shape[1]
    assert bool(episodes["next", "terminated"].squeeze(-1)[rows, lengths - 1][short].all())
    # Each step starts where the last one ended: nothing reset inside a row.
    follows = episodes["observation"][:, 1:] == episodes["next", "observation"][:, :-1]
    assert bool(follows.all(-1)[mask[:, 1:]].all())
    assert not episodes.exclude("collector")[~mask].any()
    return lengths


@pytest.mark.parametrize("schedule,num_envs", [("episode", 4), ("cycle", 4), ("cycle", 2)])
def test_a_terminating_env_stores_each_episode_up_to_its_done(schedule, num_envs):
    cycle, step, buffer = make_cycle(schedule, num_envs=num_envs, env=terminating_env(num_envs))
    lengths = []
    for _ in range(3):
        episodes = cycle.run()["episodes"]
        assert episodes.batch_size == (4, HORIZON)
        lengths.append(check_whole_padded_episodes(episodes))
    lengths = torch.cat(lengths)
    assert bool((lengths < HORIZON).any()) and bool((lengths == HORIZON).any())
    stored = buffer[:]
    assert torch.equal(stored["collector", "mask"].sum(-1), lengths)
    assert buffer.num_transitions == int(lengths.sum())
    assert step.updates == 3 * 4 * 3  # every episode learns, however short


def test_warm_up_counts_valid_transitions():
    cycle, step, buffer = make_cycle(
        "episode",
        warmup_steps=4 * HORIZON,
        env=terminating_env(),
        policy=TensorDictModule(
            lambda o, g: (g - o).clamp(-1, 1), ["observation", "desired_goal"], ["action"]
        ),
    )
    cycle.warmup_steps = 0
    cycle.run()  # goal-directed: some episodes end early
    assert buffer.num_transitions < len(buffer) * HORIZON
    cycle.warmup_steps = 4 * HORIZON
    assert not cycle.warm  # 4 stored episodes, fewer than 4 * 20 transitions
    cycle.warmup_steps = buffer.num_transitions
    assert cycle.warm


@pytest.mark.parametrize("warmup_steps", [0, 1000], ids=["policy", "random actions"])
def test_cycle_schedule_rolls_out_fixed_length_episodes_as_it_always_has(warmup_steps):
    """The cycle now rolls out with break_when_all_done: where no episode ends early, its
    episodes are bit for bit those of the rollout it always made."""
    cycle, _, buffer = make_cycle("cycle", warmup_steps=warmup_steps)
    torch.manual_seed(4)
    episodes = cycle.run()["episodes"]
    env = make_point_env(num_envs=4, seed=0)
    policy = VersionedPolicy(CountingStep()) if warmup_steps == 0 else None
    torch.manual_seed(4)
    with torch.no_grad():
        expected = env.rollout(HORIZON, policy, break_when_any_done=False, set_truncated=True)
    assert set(episodes.keys(True, True)) == set(expected.keys(True, True))
    assert all(
        torch.equal(episodes.get(key), expected.get(key)) for key in expected.keys(True, True)
    )
    assert "collector" not in buffer.storage._storage.keys()


def test_rollout_normalizer_data_reads_valid_transitions_only():
    cycle, step, _ = make_cycle("episode", env=terminating_env(), normalizer_data="rollout")
    lengths = check_whole_padded_episodes(cycle.run()["episodes"])
    assert bool((lengths < HORIZON).any())
    assert step.normalizer_rows == lengths.tolist()


def test_an_achieved_goal_of_another_name_is_taken_from_the_sampler():
    """The contract check asked for an achieved_goal_key the cycle does not have (issue #42)."""
    from torchrl.envs import RenameTransform

    env = TransformedEnv(
        make_point_env(num_envs=2, seed=0),
        RenameTransform(["achieved_goal"], ["ag"], create_copy=False),
    )
    step = CountingStep()
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(point_reward_fn(), achieved_goal_key="ag"), capacity=10, batch_size=8
    )
    cycle = TrainingCycle(env, VersionedPolicy(step), buffer, step, episodes=2, horizon=HORIZON,
                          updates_per_episode=1, warmup_steps=0)  # fmt: skip
    assert cycle.run()["episodes"].batch_size == (2, HORIZON)
