import pytest
import torch
from tensordict import TensorDict

from torchrl_hgg.episodes import pad_episodes
from torchrl_hgg.replay import (
    HERSampler,
    HERStrategy,
    Prioritization,
    TrajectoryEnergy,
    TrajectoryReplayBuffer,
)
from torchrl_hgg.testing import make_point_env, point_reward_fn

T = 6


def tagged_episodes(first_id: int, num: int, horizon: int = T) -> TensorDict:
    """Episodes whose achieved goal at step t of episode e is (e, t, 0); desired goal (e, -1, 1)."""
    ids = torch.arange(first_id, first_id + num, dtype=torch.float32)
    steps = torch.arange(horizon + 1, dtype=torch.float32)
    ag = torch.stack([ids[:, None].expand(num, horizon + 1), steps.expand(num, horizon + 1)], -1)
    ag = torch.cat([ag, torch.zeros(num, horizon + 1, 1)], -1)
    desired = torch.stack(
        [ids[:, None].expand(num, horizon), -torch.ones(num, horizon), torch.ones(num, horizon)],
        -1,
    )
    return TensorDict(
        {
            "observation": ag[:, :-1, :2].clone(),
            "achieved_goal": ag[:, :-1].clone(),
            "desired_goal": desired,
            "action": torch.zeros(num, horizon, 2),
            "next": {
                "observation": ag[:, 1:, :2].clone(),
                "achieved_goal": ag[:, 1:].clone(),
                "desired_goal": desired.clone(),
                "reward": -torch.ones(num, horizon, 1),
            },
        },
        batch_size=[num, horizon],
    )


class CountingReward:
    def __init__(self):
        self.calls = 0

    def __call__(self, achieved_goal, desired_goal):
        self.calls += 1
        return -(achieved_goal != desired_goal).any(-1).float()


def make_buffer(
    capacity=20, batch_size=512, seed=0, reward_fn=None, horizon=None, **sampler_kwargs
):
    sampler = HERSampler(reward_fn or CountingReward(), **sampler_kwargs)
    buffer = TrajectoryReplayBuffer(
        sampler=sampler, capacity=capacity, batch_size=batch_size, horizon=horizon
    )
    buffer.set_rng(torch.Generator().manual_seed(seed))
    return buffer


def check_goals(batch, horizon=T, strategy="future"):
    """Relabelled goals come from the same episode and strictly later steps; returns the mask."""
    episode, step = batch["achieved_goal"][:, 0], batch["achieved_goal"][:, 1]
    goal = batch["desired_goal"]
    relabelled = goal[:, 2] == 0
    assert torch.equal(goal[:, 0], episode)  # never another trajectory
    assert torch.equal(batch["next", "desired_goal"], goal)
    goal_step = goal[relabelled, 1]
    assert (goal_step > step[relabelled]).all()  # never ag_t itself, never the past
    assert (goal_step <= horizon).all()
    if strategy == "final":
        assert (goal_step == horizon).all()
    # the stored row and step are the ones reported in "index"
    assert torch.equal(batch["index"][:, 1].float(), step)
    return relabelled


def test_future_goals_same_trajectory_and_later_steps():
    buffer = make_buffer()
    buffer.extend(tagged_episodes(0, 10))
    batch = buffer.sample(4000)
    relabelled = check_goals(batch)
    # every future step is reachable, with equal probability: from t = 0, t' is uniform on 1..T
    step, goal_step = batch["achieved_goal"][:, 1], batch["desired_goal"][:, 1]
    from_start = goal_step[relabelled & (step == 0)]
    counts = torch.bincount(from_start.long(), minlength=T + 1)[1:]
    assert (counts > 0).all()
    expected = from_start.numel() / T
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 25  # 5 dof: p ~ 1e-4
    # from the last step the only future goal is the final one
    assert (goal_step[relabelled & (step == T - 1)] == T).all()


@pytest.mark.parametrize("her_ratio", [0.0, 0.3, 0.8, 1.0])
def test_relabelled_fraction(her_ratio):
    buffer = make_buffer(her_ratio=her_ratio)
    buffer.extend(tagged_episodes(0, 10))
    relabelled = check_goals(buffer.sample(20000))
    assert abs(relabelled.float().mean().item() - her_ratio) < 0.015


def test_rewards_match_one_reward_fn_call():
    reward_fn = CountingReward()
    buffer = make_buffer(reward_fn=reward_fn)
    buffer.extend(tagged_episodes(0, 10))
    batch = buffer.sample()
    assert reward_fn.calls == 1
    expected = reward_fn(batch["next", "achieved_goal"], batch["desired_goal"])
    assert batch["next", "reward"].shape == (512, 1)
    assert torch.equal(batch["next", "reward"].squeeze(-1), expected)
    # a goal reached right at the next step is a success
    hit = batch["desired_goal"][:, 1] == batch["achieved_goal"][:, 1] + 1
    assert hit.any() and (batch["next", "reward"].squeeze(-1)[hit] == 0).all()


def test_final_strategy_uses_last_achieved_goal():
    buffer = make_buffer(strategy="final", her_ratio=1.0)
    buffer.extend(tagged_episodes(0, 10))
    relabelled = check_goals(buffer.sample(), strategy="final")
    assert relabelled.all()


def test_fifo_wraparound_with_batched_extend():
    buffer = make_buffer(capacity=5)
    assert buffer.extend(tagged_episodes(0, 3)).tolist() == [0, 1, 2]
    assert buffer.extend(tagged_episodes(3, 3)).tolist() == [3, 4, 0]  # full buffer, wraps
    stored = buffer.storage[:]["achieved_goal"][:, 0, 0].tolist()
    assert stored == [5, 1, 2, 3, 4]
    buffer.extend(tagged_episodes(6, 7))  # more episodes than capacity in one batch
    stored = sorted(buffer.storage[:]["achieved_goal"][:, 0, 0].tolist())
    assert stored == [8, 9, 10, 11, 12] and len(buffer) == 5
    batch = buffer.sample(2000)
    check_goals(batch)
    assert set(batch["achieved_goal"][:, 0].long().tolist()) == {8, 9, 10, 11, 12}


@pytest.mark.parametrize("episodes", [3, 8], ids=["partly-filled", "wrapped"])
def test_minibatch_reads_the_same_rows_as_the_storage_index(episodes):
    buffer = make_buffer(capacity=5)
    buffer.extend(tagged_episodes(0, episodes))
    storage = buffer.storage
    trajectory = torch.tensor([0, 2, 1, 2, len(storage) - 1])
    step = torch.tensor([0, T - 1, 3, 3, 1])
    fast = storage.get((trajectory, step))
    assert torch.equal(
        fast["achieved_goal"][:, :2],
        torch.stack([storage[:]["achieved_goal"][trajectory, 0, 0], step.float()], -1),
    )
    full = storage[:][trajectory, step]
    # The keys the sampler relabels are not read: its values replace them.
    assert set(full.keys(True, True)) - set(fast.keys(True, True)) == {
        "desired_goal",
        ("next", "desired_goal"),
        ("next", "reward"),
    }
    assert (fast == full.select(*fast.keys(True, True))).all() and fast.batch_size == (5,)
    with pytest.raises(IndexError, match=f"index {len(storage)} is out of range"):
        storage.get((torch.tensor([len(storage)]), torch.tensor([0])))


def test_single_episode_add_and_extend():
    buffer = make_buffer(capacity=3)
    episodes = tagged_episodes(0, 4)
    assert buffer.add(episodes[0]) == 0
    assert buffer.extend(episodes[1]).tolist() == [1]
    assert len(buffer) == 2
    check_goals(buffer.sample())
    with pytest.raises(ValueError, match="T=6"):
        buffer.extend(tagged_episodes(0, 2, horizon=T + 1))


def test_relabel_covers_each_transition_once():
    sampler = HERSampler(CountingReward(), her_ratio=0.5)
    sampler._rng = torch.Generator().manual_seed(0)
    out = sampler.relabel(tagged_episodes(0, 40))
    assert out.batch_size == (40 * T,)
    pairs = out["achieved_goal"][:, :2]
    assert torch.unique(pairs, dim=0).shape[0] == 40 * T
    relabelled = check_goals(out.set("index", torch.stack([pairs[:, 0], pairs[:, 1]], -1).long()))
    assert abs(relabelled.float().mean().item() - 0.5) < 0.05


def test_real_rollout_rewards_consistent():
    env = make_point_env(num_envs=3, seed=0)
    episodes = env.rollout(20, break_when_any_done=False)
    buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn(), her_ratio=0.0))
    buffer.extend(episodes)
    batch = buffer.sample(64)
    row, step = batch["index"].unbind(-1)
    assert torch.equal(batch["next", "reward"], episodes["next", "reward"][row, step])
    assert torch.equal(batch["observation"], episodes["observation"][row, step])


def moving_episodes(speeds, horizon=T):
    """Episodes of 3-D goals moving at constant acceleration `speed` along x: energy grows with it."""
    num = len(speeds)
    episodes = tagged_episodes(0, num, horizon)
    steps = torch.arange(horizon + 1, dtype=torch.float32)
    x = torch.tensor(speeds, dtype=torch.float32)[:, None] * steps**2
    ag = torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], -1)
    episodes["achieved_goal"] = ag[:, :-1]
    episodes["next", "achieved_goal"] = ag[:, 1:]
    episodes["observation"] = torch.arange(num, dtype=torch.float32)[:, None, None].expand(
        num, horizon, 2
    )
    return episodes


def test_energy_prioritised_frequencies():
    speeds = [0.0, 1e-4, 2e-4, 4e-4]
    energy_fn = TrajectoryEnergy(clip_energy=100.0)
    episodes = moving_episodes(speeds)
    energy = energy_fn(episodes["achieved_goal"], episodes["next", "achieved_goal"])
    assert energy[0] == 0 and (energy[1:].diff() > 0).all()
    buffer = make_buffer(prioritization="energy", energy_fn=energy_fn)
    buffer.extend(episodes)
    n = 20000
    rows = buffer.sample(n)["index"][:, 0]
    counts = torch.bincount(rows, minlength=4).double()
    assert counts[0] == 0  # no energy, never drawn
    expected = n * energy.double() / energy.sum()
    chi2 = ((counts[1:] - expected[1:]) ** 2 / expected[1:]).sum()
    assert chi2 < 20  # 2 dof: p ~ 5e-5


def test_energy_computed_once_per_write_and_after_wrap():
    calls = []

    def energy_fn(ag, next_ag):
        calls.append(ag.shape[0])
        return ag[:, 0, 0] + 1.0  # energy = episode tag + 1

    buffer = make_buffer(capacity=4, prioritization="energy", energy_fn=energy_fn)
    buffer.extend(tagged_episodes(0, 3))
    for _ in range(3):
        buffer.sample(8)
    assert calls == [3]
    buffer.extend(tagged_episodes(3, 3))  # overwrites the rows of episodes 0 and 1
    rows = buffer.sample(20000)["achieved_goal"][:, 0]
    assert calls == [3, 3]
    counts = torch.bincount(rows.long(), minlength=6)[2:].double()
    expected = 20000 * torch.tensor([3.0, 4.0, 5.0, 6.0]) / 18
    assert ((counts - expected) ** 2 / expected).sum() < 20


def test_zero_energy_falls_back_to_uniform():
    buffer = make_buffer(prioritization="energy", energy_fn=TrajectoryEnergy())
    buffer.extend(moving_episodes([0.0, 0.0, 0.0, 0.0]))
    rows = buffer.sample(8000)["index"][:, 0]
    counts = torch.bincount(rows, minlength=4)
    assert (counts > 1700).all()


def test_options_accept_strings():
    sampler = HERSampler(CountingReward(), strategy="final", prioritization="energy")
    assert sampler.strategy is HERStrategy.FINAL
    assert sampler.prioritization is Prioritization.ENERGY
    assert isinstance(sampler.energy_fn, TrajectoryEnergy)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: HERSampler(CountingReward(), her_ratio=1.5), "her_ratio"),
        (lambda: HERSampler(CountingReward(), her_ratio=-0.1), "her_ratio"),
        (lambda: HERSampler(CountingReward(), strategy="past"), "'past'"),
        (lambda: HERSampler(CountingReward(), prioritization="rank"), "'rank'"),
        (lambda: HERSampler(None), "reward_fn"),
        (
            lambda: TrajectoryReplayBuffer(sampler=HERSampler(CountingReward()), capacity=0),
            "capacity",
        ),
        (
            lambda: TrajectoryReplayBuffer(sampler=HERSampler(CountingReward()), batch_size=0),
            "batch_size",
        ),
        (lambda: TrajectoryReplayBuffer(sampler="her"), "sampler"),
    ],
)
def test_bad_hyperparameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_sample_calls_raise():
    buffer = make_buffer()
    with pytest.raises(RuntimeError, match="empty"):
        buffer.sample(4)
    buffer.extend(tagged_episodes(0, 2))
    with pytest.raises(ValueError, match="batch_size"):
        buffer.sample(0)
    with pytest.raises(ValueError, match="batch size"):
        buffer.extend(tagged_episodes(0, 2).unsqueeze(0))


@pytest.mark.parametrize("stored", [3, 20, 26])  # partly filled, exactly full, wrapped
def test_state_dict_keeps_filled_rows_and_resumes_exactly(tmp_path, stored):
    buffer = make_buffer(prioritization="energy")
    buffer.extend(tagged_episodes(0, stored))
    torch.save(buffer.state_dict(), tmp_path / "buffer.pt")
    saved = torch.load(tmp_path / "buffer.pt", weights_only=True)
    rows = {v.shape[0] for v in saved["_storage"]["_storage"].values()}
    assert rows == {min(stored, 20)}
    restored = make_buffer(prioritization="energy")
    restored.load_state_dict(saved)
    assert len(restored) == len(buffer)
    for each in (buffer, restored):
        each.extend(tagged_episodes(100, 4))  # the next writes land in the same rows
        each.set_rng(torch.Generator().manual_seed(5))
    torch.manual_seed(1)
    first = buffer.sample()
    torch.manual_seed(1)
    second = restored.sample()
    assert torch.equal(first["achieved_goal"], second["achieved_goal"])
    assert torch.equal(first["desired_goal"], second["desired_goal"])
    with pytest.raises(ValueError, match="more than this buffer's capacity=5"):
        make_buffer(capacity=5).load_state_dict(
            {
                **saved,
                "_storage": {
                    **saved["_storage"],
                    "_storage": buffer.state_dict()["_storage"]["_storage"],
                },
            }
        )


def goal_episodes(num: int, goal_dim: int, gen: torch.Generator) -> TensorDict:
    """Episodes with random walks as achieved goals (quaternion parts normalised for 7-D)."""
    ag = torch.cumsum(0.02 * torch.randn(num, T + 1, goal_dim, generator=gen), 1)
    desired = torch.randn(num, 1, goal_dim, generator=gen).expand(num, T, goal_dim).clone()
    if goal_dim == 7:
        ag[..., 3:] = torch.nn.functional.normalize(ag[..., 3:] + 1.0, dim=-1)
        desired[..., 3:] = torch.nn.functional.normalize(desired[..., 3:], dim=-1)
    episodes = tagged_episodes(0, num)
    episodes["achieved_goal"] = ag[:, :-1].clone()
    episodes["desired_goal"] = desired
    episodes["next", "achieved_goal"] = ag[:, 1:].clone()
    episodes["next", "desired_goal"] = desired.clone()
    return episodes


@pytest.mark.parametrize("strategy", ["future", "final"])
@pytest.mark.parametrize("prioritization", ["none", "energy"])
@pytest.mark.parametrize(
    ("env_id", "goal_dim"),
    [
        ("torchrl_hgg/FetchPush-interval-v0", 3),
        ("torchrl_hgg/HandManipulateEggRotate-interval-v0", 7),
    ],
)
def test_sample_many_is_successive_samples_bit_for_bit(strategy, prioritization, env_id, goal_dim):
    import torchrl_hgg  # noqa: F401  (registers the envs)
    from torchrl_hgg.envs.make import make_reward_fn

    gen = torch.Generator().manual_seed(1)
    buffer = make_buffer(
        capacity=30,
        batch_size=64,
        reward_fn=make_reward_fn(env_id),
        strategy=strategy,
        prioritization=prioritization,
        energy_fn=TrajectoryEnergy(clip_energy=100.0),
    )
    buffer.extend(goal_episodes(40, goal_dim, gen))  # wraps: the oldest 10 overwritten
    state = buffer._rng.get_state()
    one_by_one = torch.stack([buffer.sample() for _ in range(5)])
    after_one_by_one = buffer._rng.get_state()
    buffer._rng.set_state(state)
    at_once = buffer.sample_many(5)
    assert at_once.batch_size == (5, 64)
    assert set(at_once.keys(True, True)) == set(one_by_one.keys(True, True))
    for key, value in one_by_one.items(True, True):
        assert torch.equal(at_once[key], value), key
    # The random stream is left where the successive samples leave it.
    assert torch.equal(buffer._rng.get_state(), after_one_by_one)
    assert (at_once["next", "reward"] == 0).any() and (at_once["next", "reward"] < 0).any()


def test_sample_many_without_her_sampler_stacks_samples():
    from torchrl.data.replay_buffers import RandomSampler

    buffer = TrajectoryReplayBuffer(sampler=RandomSampler(), capacity=4, batch_size=3)
    buffer.extend(tagged_episodes(0, 4))
    assert buffer.sample_many(2).batch_size == (2, 3, T)


def test_bad_sample_many_calls_raise():
    buffer = make_buffer()
    buffer.extend(tagged_episodes(0, 2))
    with pytest.raises(ValueError, match="count"):
        buffer.sample_many(0)
    with pytest.raises(ValueError, match="batch_size"):
        buffer.sample_many(2, batch_size=-1)


def test_keys_left_unread_change_no_minibatch():
    buffer = make_buffer(prioritization="energy", energy_fn=TrajectoryEnergy(clip_energy=100.0))
    buffer.extend(goal_episodes(8, 3, torch.Generator().manual_seed(0)))
    state = buffer._rng.get_state()
    batch = buffer.sample()
    buffer._rng.set_state(state)
    buffer.storage.skip_keys = ()  # read every stored key, as the buffer once did
    every_key_read = buffer.sample()
    assert set(batch.keys(True, True)) == set(every_key_read.keys(True, True))
    assert (batch == every_key_read).all()


def test_sample_keys_choose_what_a_minibatch_carries():
    sampler = HERSampler(CountingReward())
    buffer = TrajectoryReplayBuffer(
        sampler=sampler, capacity=4, batch_size=16, sample_keys=["observation", ("next", "done")]
    )
    episodes = tagged_episodes(0, 3)
    episodes["next", "done"] = torch.zeros(3, T, 1, dtype=torch.bool)
    buffer.extend(episodes)
    batch = buffer.sample()
    assert set(batch.keys(True, True)) == {
        "observation",
        ("next", "done"),
        "desired_goal",
        ("next", "desired_goal"),
        ("next", "reward"),
        "index",
    }
    row, step = batch["index"].unbind(-1)
    assert torch.equal(batch["observation"], episodes["observation"][row, step])


def plain_buffer(capacity=10):
    """TorchRL's own buffer with the HER sampler, as examples/ddpg_hgg.py uses it."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity),
        sampler=HERSampler(point_reward_fn()),
        batch_size=64,
    )


def test_rows_that_straddle_episodes_are_refused():
    """Issue #42, finding 6: collector batches stored as they come (rows of 30 frames of
    20-step episodes) would relabel goals with another episode's."""
    frames = make_point_env(num_envs=2, seed=0).rollout(30, break_when_any_done=False)
    buffer = plain_buffer()
    buffer.extend(frames)
    with pytest.raises(RuntimeError, match=r"row 0 has a done flag at step 19 of its 30"):
        buffer.sample()
    with pytest.raises(RuntimeError, match="TrajectoryReplayBuffer, whose extend cuts"):
        buffer.sample()  # refused until the rows are replaced
    flat = plain_buffer(100)
    flat.extend(frames.reshape(-1))
    with pytest.raises(RuntimeError, match="storage of single transitions.*TrajectoryReplay"):
        flat.sample()
    # Cut into whole episodes, the same frames are fine.
    whole = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), capacity=10)
    whole.extend(frames)
    assert whole.sample(8).batch_size == (8,)


def test_episode_ends_are_checked_once_per_write():
    """Issue #42, finding 6: the check reads only the rows written since the last sample."""
    env = make_point_env(num_envs=2, seed=0)
    buffer = plain_buffer()
    buffer.extend(env.rollout(20, break_when_any_done=False))
    buffer.sample()
    done = buffer.storage._storage["next", "done"]
    done[0, 3] = True  # not a write: the rows already checked are not read again
    buffer.sample()
    buffer.extend(env.rollout(20, break_when_any_done=False))
    buffer.sample()  # rows 2 and 3 are whole episodes
    done[2, 3] = True
    buffer.sampler.extend(torch.tensor([2]))  # what a write of row 2 reports
    with pytest.raises(RuntimeError, match="1 stored row.*row 2 has a done flag at step 3"):
        buffer.sample()


# Episodes that end early: padded to T with ("collector", "mask").


def variable_episodes(first_id: int, lengths: list[int], horizon: int = T) -> TensorDict:
    """Tagged episodes of the given lengths, each ending with done, padded to ``horizon``."""
    full = tagged_episodes(first_id, len(lengths), horizon)
    full["next", "done"] = torch.zeros(len(lengths), horizon, 1, dtype=torch.bool)
    episodes = []
    for row, length in enumerate(lengths):
        episode = full[row, :length].clone()
        episode["next", "done"][-1] = True
        episodes.append(episode)
    return pad_episodes(episodes, horizon)


LENGTHS = [1, 3, 6, 2, 6, 4]


@pytest.mark.parametrize("strategy", ["future", "final"])
@pytest.mark.parametrize("prioritization", ["none", "energy"])
def test_variable_lengths_draw_valid_steps_and_goals_of_the_episode(strategy, prioritization):
    buffer = make_buffer(
        batch_size=6000, her_ratio=1.0, strategy=strategy, prioritization=prioritization
    )
    buffer.extend(variable_episodes(0, LENGTHS))
    batch = buffer.sample()
    row, step = batch["index"].unbind(-1)
    length = torch.tensor(LENGTHS)[row]
    assert bool((step < length).all())  # only valid steps
    assert torch.equal(batch["achieved_goal"][:, 0], row.float())  # the stored row's own
    goal = batch["desired_goal"]
    assert torch.equal(goal[:, 0], row.float())  # the same episode's goal...
    assert bool((goal[:, 1] > step).all()) and bool((goal[:, 1] <= length).all())  # ...in it
    if strategy == "final":
        assert torch.equal(goal[:, 1], length.float())
    else:  # every later step of its own episode, and only those
        pairs = set(zip(row.tolist(), step.tolist(), goal[:, 1].long().tolist(), strict=True))
        expected = {
            (e, t, g) for e, n in enumerate(LENGTHS) for t in range(n) for g in range(t + 1, n + 1)
        }
        assert pairs == expected
    if prioritization == "energy":
        # Every step moves the goal by 1 per 0.04 s: each episode's first gain is capped at
        # 0.5, and the jump to the zeros of its padding counts for nothing.
        energy = buffer.sampler._energy[: len(LENGTHS)]
        assert torch.equal(energy, torch.full_like(energy, 0.5))
    else:  # uniformly over the valid transitions: rows as often as they are long
        counts = torch.bincount(row, minlength=len(LENGTHS)).float()
        expected = torch.tensor(LENGTHS) / sum(LENGTHS) * row.numel()
        assert bool(((counts - expected).abs() < 0.15 * expected + 30).all())


def todays_draws(gen, num_stored, batch_size, her_ratio, strategy, energy=None):
    """The (trajectory, step, goal step) draws of fixed-length episodes, as they always were."""
    if energy is None:
        trajectory = torch.randint(num_stored, (batch_size,), generator=gen)
    else:
        trajectory = torch.multinomial(energy, batch_size, replacement=True, generator=gen)
    step = torch.randint(T, (batch_size,), generator=gen)
    relabel = torch.rand(batch_size, generator=gen) < her_ratio
    if strategy == "final":
        return trajectory, step, relabel, torch.full_like(step, T - 1)
    offset = (torch.rand(batch_size, generator=gen) * (T - step)).long()
    return trajectory, step, relabel, (step + offset).clamp_(max=T - 1)


@pytest.mark.parametrize("strategy", ["future", "final"])
@pytest.mark.parametrize("prioritization", ["none", "energy"])
@pytest.mark.parametrize("stored_mask", [False, True], ids=["no mask", "all-true mask"])
def test_fixed_length_storage_draws_todays_numbers_bit_for_bit(
    strategy, prioritization, stored_mask
):
    """The fast path: full-length episodes, with no mask stored or an all-true one (the short
    episodes that brought it overwritten), give the batches fixed-length storage always gave."""
    gen = torch.Generator().manual_seed(3)
    episodes = goal_episodes(8, 3, gen)
    episodes["next", "done"] = torch.zeros(8, T, 1, dtype=torch.bool)
    episodes["next", "done"][:, -1] = True
    buffer = make_buffer(
        capacity=8,
        batch_size=256,
        horizon=T,
        reward_fn=point_reward_fn(),
        her_ratio=0.8,
        strategy=strategy,
        prioritization=prioritization,
    )
    if stored_mask:
        short = episodes[:1, :2].clone()
        short["next", "done"][:, -1] = True  # ends with done: stored padded, with the mask
        buffer.extend(short)
        buffer.sample()
    buffer.extend(episodes[int(stored_mask) :])
    if stored_mask:
        buffer.extend(episodes[:1])  # row 0 again: the same rows as without the short one
        assert bool(buffer.storage._storage["collector", "mask"].all())
    else:
        assert "collector" not in buffer.storage._storage.keys()
    for count in (1, 3):
        buffer.set_rng(torch.Generator().manual_seed(11))
        batches = buffer.sample_many(count).reshape(-1)
        gen = torch.Generator().manual_seed(11)
        energy = None
        if prioritization == "energy":
            energy = TrajectoryEnergy()(
                episodes["achieved_goal"], episodes["next", "achieved_goal"]
            )
            energy = energy.double()
        draws = [todays_draws(gen, 8, 256, 0.8, strategy, energy) for _ in range(count)]
        trajectory, step, relabel, goal_step = (
            torch.cat(parts) for parts in zip(*draws, strict=True)
        )
        assert torch.equal(batches["index"], torch.stack([trajectory, step], -1))
        goal = torch.where(
            relabel[:, None],
            episodes["next", "achieved_goal"][trajectory, goal_step],
            episodes["desired_goal"][trajectory, step],
        )
        assert torch.equal(batches["desired_goal"], goal)
        reward = point_reward_fn()(episodes["next", "achieved_goal"][trajectory, step], goal)
        assert torch.equal(batches["next", "reward"], reward[:, None])


def test_a_short_episode_brings_the_mask_and_the_buffer_counts_valid_steps():
    buffer = make_buffer(capacity=4, batch_size=256, her_ratio=1.0)
    buffer.extend(variable_episodes(0, [T, T]).exclude("collector"))
    buffer.sample()
    assert "collector" not in buffer.storage._storage.keys() and buffer.num_transitions == 2 * T
    short = variable_episodes(2, [2]).exclude("collector")[:, :2]  # no mask, ends with done
    buffer.extend(short)
    mask = buffer.storage._storage["collector", "mask"]
    assert mask[:3].sum(-1).tolist() == [T, T, 2] and buffer.num_transitions == 2 * T + 2
    row, step = buffer.sample()["index"].unbind(-1)
    assert bool((step[row == 2] < 2).all()) and bool((row == 2).any())
    # Full episodes written after it get an all-true mask; padding is zeros.
    buffer.extend(variable_episodes(3, [T]).exclude("collector"))
    assert mask[3].all() and not buffer.storage._storage[2, 2:].exclude("collector", "index").any()


def test_episodes_that_do_not_fit_are_refused_with_the_fix():
    buffer = make_buffer()
    buffer.extend(tagged_episodes(0, 2))
    with pytest.raises(
        ValueError,
        match=f"an episode of {T + 2} steps is longer than the buffer's T={T} \\(the length of the first",
    ):
        buffer.extend(tagged_episodes(0, 2, horizon=T + 2))
    with pytest.raises(
        ValueError, match="an episode of 8 steps is longer .*horizon=<the env's time"
    ):
        buffer.extend(variable_episodes(0, [8, 3], horizon=9))
    # Wider than T but no episode longer (a collector pads to its longest): cut to T.
    buffer.extend(variable_episodes(5, [3, 4], horizon=9))
    assert buffer.storage._storage["collector", "mask"][2:4].sum(-1).tolist() == [3, 4]
    cut = tagged_episodes(0, 2)[:, :3]  # an episode that did not end: not whole
    cut["next", "done"] = torch.zeros(2, 3, 1, dtype=torch.bool)
    with pytest.raises(
        ValueError,
        match=f"episodes of 3 steps without a \\('collector', 'mask'\\) do not end with \\('next', 'done'\\).*T={T}",
    ):
        buffer.extend(cut)
    sized = TrajectoryReplayBuffer(sampler=HERSampler(CountingReward()), horizon=10)
    sized.extend(variable_episodes(0, [4], horizon=4))  # the first write is padded to horizon
    assert sized.storage._storage.shape[1] == 10
    with pytest.raises(
        ValueError,
        match="mask_key='valid' but its HERSampler reads mask_key=\\('collector', 'mask'\\)",
    ):
        TrajectoryReplayBuffer(sampler=HERSampler(CountingReward()), mask_key="valid")


def test_whole_episode_check_reads_the_mask():
    buffer = make_buffer()
    episodes = variable_episodes(0, [3, T])
    buffer.extend(episodes)
    buffer.sample()  # done at each episode's last valid step: whole episodes
    episodes["next", "done"][1, 1] = True
    buffer.extend(episodes)
    with pytest.raises(
        RuntimeError, match="row 3 has a done flag at step 1 of its 6, before its last valid one"
    ):
        buffer.sample()
    holes = variable_episodes(0, [3])
    holes["collector", "mask"][0, 1] = False
    with pytest.raises(ValueError, match="mask'\\) of episode 0 is \\[1, 0, 1, 0, 0, 0\\]"):
        make_buffer().extend(holes)
    buffer.storage._storage["collector", "mask"][2, 1] = False
    buffer.sampler.extend(torch.tensor([2]))  # what a write of row 2 reports
    with pytest.raises(ValueError, match="mask'\\) of stored row 2 is \\[1, 0, 1, 0, 0, 0\\]"):
        buffer.sample()


def test_state_dict_with_a_mask_resumes_exactly(tmp_path):
    buffer = make_buffer(prioritization="energy")
    buffer.extend(variable_episodes(0, LENGTHS))
    torch.save(buffer.state_dict(), tmp_path / "buffer.pt")
    restored = make_buffer(prioritization="energy")
    restored.load_state_dict(torch.load(tmp_path / "buffer.pt", weights_only=True))
    for each in (buffer, restored):
        each.extend(variable_episodes(10, [2, 5]))
        each.set_rng(torch.Generator().manual_seed(5))
    first, second = buffer.sample(), restored.sample()
    assert torch.equal(first["index"], second["index"])
    assert torch.equal(first["desired_goal"], second["desired_goal"])
    assert restored.num_transitions == buffer.num_transitions == sum(LENGTHS) + 7


def test_relabel_gives_each_valid_transition_once():
    sampler = HERSampler(CountingReward(), her_ratio=1.0)
    episodes = variable_episodes(0, LENGTHS)
    out = sampler.relabel(episodes)
    assert out.batch_size == (sum(LENGTHS),)
    episode, step = out["achieved_goal"][:, 0].long(), out["achieved_goal"][:, 1].long()
    assert sorted(zip(episode.tolist(), step.tolist(), strict=True)) == [
        (e, t) for e, n in enumerate(LENGTHS) for t in range(n)
    ]
    goal = out["desired_goal"]
    assert torch.equal(goal[:, 0].long(), episode)
    assert bool((goal[:, 1].long() > step).all())
    assert bool((goal[:, 1].long() <= torch.tensor(LENGTHS)[episode]).all())


@pytest.mark.parametrize("prioritization", ["none", "energy"])
def test_sample_many_is_successive_samples_with_variable_lengths(prioritization):
    buffer = make_buffer(batch_size=16, prioritization=prioritization)
    buffer.extend(variable_episodes(0, LENGTHS))
    buffer.set_rng(torch.Generator().manual_seed(2))
    batches = buffer.sample_many(4)
    buffer.set_rng(torch.Generator().manual_seed(2))
    one_by_one = torch.stack([buffer.sample() for _ in range(4)])
    assert bool((batches == one_by_one).all())
