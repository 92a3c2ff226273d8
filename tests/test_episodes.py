"""EpisodeAssembler and the stores that use it: whole episodes from every collector layout.

Frames are tagged with their episode and step, so a test can prove that no
stored trajectory mixes two episodes.
"""

import pytest
import torch
from tensordict import TensorDict

from torchrl_hgg.episodes import EpisodeAssembler, pad_episodes
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
from torchrl_hgg.testing import make_point_env

T, ENVS, EPISODES = 5, 3, 4  # each env runs 4 episodes of 5 steps back to back


def tagged_frames():
    """[ENVS, EPISODES * T] frames as a collector yields them; achieved goal = (episode id, step)."""
    frames = EPISODES * T
    step = torch.arange(frames) % T
    episode = torch.arange(ENVS)[:, None] * EPISODES + torch.arange(frames)[None] // T
    goal = torch.stack([episode.float(), step.expand(ENVS, frames).float()], -1)
    done = (step == T - 1).expand(ENVS, frames)[..., None]
    return TensorDict(
        {
            "observation": goal.clone(),
            "achieved_goal": goal.clone(),
            "desired_goal": torch.full((ENVS, frames, 2), -1.0),
            "collector": {"traj_ids": episode},
            "next": {
                "achieved_goal": goal + torch.tensor([0.0, 1.0]),
                "done": done,
                "reward": -torch.ones(ENVS, frames, 1),
            },
        },
        batch_size=[ENVS, frames],
    )


def assert_whole_episodes(episodes, count):
    assert episodes.batch_size == (count, T)
    tags = episodes["achieved_goal"]
    assert bool((tags[..., 0] == tags[:, :1, 0]).all())  # one episode per row
    assert bool((tags[..., 1] == torch.arange(T).float()).all())  # all its steps, in order


def split(frames, sizes):
    return [frames[:, start : start + size] for start, size in zip([0, 7, 15], sizes, strict=True)]


@pytest.mark.parametrize("layout", ["whole rows", "straddling", "flattened with ids"])
def test_every_layout_gives_whole_episodes(layout):
    frames = tagged_frames()
    if layout == "whole rows":
        batches = [frames]
    elif layout == "straddling":
        batches = split(frames, (7, 8, 5))  # no batch ends where an episode does
    else:
        batches = [batch.reshape(-1) for batch in split(frames, (7, 8, 5))]
    assembler = EpisodeAssembler()
    episodes = [e for e in (assembler(batch) for batch in batches) if e is not None]
    assert_whole_episodes(torch.cat(episodes), ENVS * EPISODES)
    assert not assembler._pending


@pytest.mark.parametrize("flatten", [False, True])
def test_buffer_and_pool_store_only_whole_episodes(flatten):
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(lambda ag, g: -(ag != g).any(-1).float(), her_ratio=1.0),
        capacity=100,
        batch_size=512,
    )
    pool = TrajectoryPool(100, threshold=0.5)
    for batch in split(tagged_frames(), (7, 8, 5)):
        batch = batch.reshape(-1) if flatten else batch
        buffer.extend(batch)
        pool.add(batch)
    assert len(buffer) == ENVS * EPISODES == len(pool)
    stored = buffer[:]
    assert_whole_episodes(stored, ENVS * EPISODES)
    # HER goals come from the same episode: the relabelled goal's tag is the transition's.
    sample = buffer.sample()
    assert torch.equal(sample["desired_goal"][:, 0], sample["achieved_goal"][:, 0])
    trajectories = pool.trajectories()["achieved_goals"]
    assert trajectories.shape == (ENVS * EPISODES, T + 1, 2)
    assert bool((trajectories[..., 0] == trajectories[:, :1, 0]).all())


def test_flattened_batch_without_ids_is_refused():
    batch = tagged_frames()[:, :7].reshape(-1).exclude("collector")
    with pytest.raises(ValueError, match="no \\('collector', 'traj_ids'\\) to tell"):
        EpisodeAssembler()(batch)
    with pytest.raises(ValueError, match="no \\('collector', 'traj_ids'\\)"):
        TrajectoryReplayBuffer(sampler=HERSampler(lambda ag, g: ag[..., 0])).extend(batch)


def test_episodes_of_different_lengths_are_padded_with_their_mask():
    frames = tagged_frames()
    frames["next", "done"] = frames["next", "done"].clone()  # an expanded view: one per env
    frames["next", "done"][0, 2] = True  # env 0's first episode ends after 3 steps
    episodes = EpisodeAssembler()(frames)
    lengths = episodes["collector", "mask"].sum(-1)
    assert episodes.batch_size == (ENVS * EPISODES + 1, T)
    assert lengths.tolist() == [3, 2] + [T] * (ENVS * EPISODES - 1)
    valid = episodes["collector", "mask"]
    tags = episodes["achieved_goal"]
    # Valid steps first, each row one episode in order; zeros after its end.
    assert torch.equal(valid, torch.arange(T) < lengths[:, None])
    assert bool((tags[..., 0] == tags[:, :1, 0])[valid].all())
    assert torch.equal(tags[:, 1:, 1][valid[:, 1:]], (tags[:, :-1, 1] + 1)[valid[:, 1:]])
    assert not episodes.exclude(("collector", "mask"))[~valid].any()
    last = episodes["next", "done"][torch.arange(len(lengths)), lengths - 1]
    assert bool(last.all())


def test_pad_episodes_validates_lengths_and_masks():
    episode = tagged_frames()[0, :T]
    with pytest.raises(ValueError, match="an episode of 5 steps does not fit length=3"):
        pad_episodes(episode, 3)
    padded = pad_episodes([episode[:2], episode], T)
    assert padded["collector", "mask"].sum(-1).tolist() == [2, T]
    assert bool((pad_episodes(padded, T) == padded).all())  # padded ones stay as they are
    # Wider than needed (a collector pads to its longest): cut to the length asked for.
    wider = pad_episodes([episode[:2], episode[:3]], T)
    assert pad_episodes(wider, 3)["collector", "mask"].sum(-1).tolist() == [2, 3]
    holes = padded.clone()
    holes["collector", "mask"][0] = torch.tensor([True, False, True, False, False])
    with pytest.raises(ValueError, match="of episode 0 is \\[1, 0, 1, 0, 0\\]: each episode"):
        pad_episodes(holes)
    # All full: the layout fixed-length episodes are stored in, without a mask.
    assert ("collector", "mask") not in pad_episodes([episode, episode]).keys(True)


def test_real_env_rollout_across_resets():
    env = make_point_env(num_envs=2, seed=0)  # 20-step episodes
    frames = env.rollout(50, break_when_any_done=False)  # resets inside; 2.5 episodes per env
    assembler = EpisodeAssembler()
    episodes = assembler(frames[:, :33])
    more = assembler(frames[:, 33:])
    assert episodes.batch_size == (2, 20) and more.batch_size == (2, 20)
    both = torch.cat([episodes, more])
    # Within an episode each step starts where the previous one ended; each ends done.
    assert torch.equal(both["observation"][:, 1:], both["next", "observation"][:, :-1])
    assert bool(both["next", "done"][:, -1].all()) and not bool(both["next", "done"][:, :-1].any())


def test_padded_pieces_of_episodes_are_refused():
    """A split_trajs batch pads the pieces it cut at its edge (issue #42 review): taken as
    whole, a piece would be an episode, and the next batch's rest another."""
    from tensordict import TensorDict

    from torchrl_hgg.episodes import EpisodeAssembler

    mask = torch.tensor([[True, True, True], [True, True, False]])
    done = torch.tensor([[False, False, True], [False, False, False]]).unsqueeze(-1)
    batch = TensorDict({"collector": {"mask": mask}, "next": {"done": done}}, [2, 3])
    with pytest.raises(ValueError, match="padded episode 1 ends after 2 of 3 steps without"):
        EpisodeAssembler()(batch)
    done[1, 1] = True  # it ended there: a whole, shorter episode
    assert EpisodeAssembler()(batch) is batch
