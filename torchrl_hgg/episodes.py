"""Whole episodes out of collector batches: what the trajectory buffer and the HGG pool store.

Episodes that end early (an env that terminates on success) are stored padded
to a common length ``T`` with a boolean ``("collector", "mask")`` of their
valid steps: the layout of TorchRL's ``trajs_per_batch`` collectors.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase, pad, unravel_key

MASK_KEY = ("collector", "mask")


def episode_lengths(episodes: TensorDictBase, *, mask_key: NestedKey = MASK_KEY) -> torch.Tensor:
    """The number of valid steps of each of ``[E, T]`` episodes, ``[E]``.

    ``T`` for every episode without ``mask_key``; with it, the count of its
    valid steps, which must come first (a prefix of each row, as collectors
    pad).

    Examples:
        >>> from tensordict import TensorDict
        >>> mask = torch.tensor([[True, True, False], [True, True, True]])
        >>> episode_lengths(TensorDict({"collector": {"mask": mask}}, [2, 3]))
        tensor([2, 3])
    """
    if episodes.batch_dims != 2:
        raise ValueError(
            f"expected episodes of batch size [E, T], got {tuple(episodes.batch_size)}."
        )
    mask = episodes.get(unravel_key(mask_key), None)
    if mask is None:
        return torch.full(
            episodes.shape[:1], episodes.shape[1], dtype=torch.long, device=episodes.device
        )
    return _mask_lengths(mask, mask_key)


def _without(data: TensorDictBase, key: NestedKey) -> TensorDictBase:
    """``data`` without ``key``, and without the sub-tensordict it leaves empty."""
    out = data.exclude(key)
    parent = key[:-1] if isinstance(key, tuple) else ()
    if parent and key in data.keys(True) and out.get(parent).is_empty():
        out = out.exclude(parent)
    return out


def _mask_lengths(
    mask: torch.Tensor, mask_key: NestedKey, *, rows: torch.Tensor | None = None
) -> torch.Tensor:
    """Valid steps per row of a ``[E, T]`` prefix mask; raises on any other mask.

    ``rows``: the storage rows ``mask`` was read from, named in the error.
    """
    if mask.dtype != torch.bool or mask.ndim != 2:
        raise ValueError(
            f"{mask_key} must be a boolean [E, T] mask of valid steps, got dtype {mask.dtype} "
            f"and shape {tuple(mask.shape)}."
        )
    lengths = mask.sum(-1)
    prefix = torch.arange(mask.shape[1], device=mask.device) < lengths[:, None]
    bad = (mask != prefix).any(-1) | (lengths == 0)
    if bad.any():
        row = int(bad.nonzero()[0, 0])
        where = f"episode {row}" if rows is None else f"stored row {int(rows[row])}"
        raise ValueError(
            f"the {mask_key} of {where} is {mask[row].int().tolist()}: each episode needs "
            "at least one valid step and its valid steps first, then only padding (the layout "
            "of TorchRL's trajs_per_batch collectors)."
        )
    return lengths


def pad_episodes(
    episodes: TensorDictBase | Sequence[TensorDictBase],
    length: int | None = None,
    *,
    mask_key: NestedKey = MASK_KEY,
) -> TensorDictBase:
    """Episodes of any lengths as one ``[E, length]`` tensordict, zero-padded, with their mask.

    Each part is one episode ``[L]`` or episodes ``[E_i, L]`` (with their own
    ``mask_key`` if they are padded already); the parts are concatenated in
    order. Steps past an episode's end are zeros, its valid steps are marked
    in ``mask_key``. Where every episode has all ``length`` steps the result
    carries no mask: fixed-length episodes keep the layout they have always
    been stored in.

    Args:
        episodes (TensorDictBase or sequence of TensorDictBase): the episodes.
        length (int, optional): the padded length ``T``. Defaults to ``None``:
            the longest episode's.

    Keyword Args:
        mask_key (NestedKey, optional): the valid-step mask, read and written.
            Defaults to ``("collector", "mask")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> short = TensorDict({"x": torch.ones(2, 1)}, [2])
        >>> long = TensorDict({"x": torch.ones(3, 1)}, [3])
        >>> padded = pad_episodes([short, long], 4)
        >>> padded["x"].squeeze(-1)
        tensor([[1., 1., 0., 0.],
                [1., 1., 1., 0.]])
        >>> padded["collector", "mask"].sum(-1)
        tensor([2, 3])
        >>> "collector" in pad_episodes([long, long]).keys()  # all full: no mask
        False
    """
    mask_key = unravel_key(mask_key)
    parts = [episodes] if isinstance(episodes, TensorDictBase) else list(episodes)
    if not parts:
        raise ValueError("pad_episodes needs at least one episode.")
    for part in parts:
        if not isinstance(part, TensorDictBase) or part.batch_dims not in (1, 2):
            raise ValueError(
                "expected episodes as tensordicts of batch size [T] or [E, T], got "
                f"{getattr(part, 'batch_size', type(part).__name__)}."
            )
    parts = [part.unsqueeze(0) if part.batch_dims == 1 else part for part in parts]
    lengths = [episode_lengths(part, mask_key=mask_key) for part in parts]
    longest = max(int(steps.max()) for steps in lengths)
    if length is None:
        length = longest
    if longest > length:
        raise ValueError(
            f"an episode of {longest} steps does not fit length={length}: pad to at least "
            f"{longest} steps, the longest episode (the env's time limit)."
        )
    if all(bool((steps == length).all()) for steps in lengths):
        return torch.cat([_without(part, mask_key)[:, :length] for part in parts])
    padded = []
    for part, steps in zip(parts, lengths, strict=True):
        valid = torch.arange(length, device=steps.device) < steps[:, None]
        part = _without(part, mask_key)
        if part.shape[1] > length:
            part = part[:, :length]
        elif part.shape[1] < length:
            part = pad(part, [0, 0, 0, length - part.shape[1]])
        # Whatever stood past an episode's end (a collector's zeros, a rollout's repeats).
        part = part.masked_fill(~valid, 0)
        part.set(mask_key, valid)
        padded.append(part)
    return torch.cat(padded)


class EpisodeAssembler:
    """Cuts batches of transitions into whole episodes, keeping unfinished ones for the next batch.

    HER relabels a transition with a goal achieved later in the same episode,
    and HGG matches targets to whole trajectories, so both need episode
    boundaries. Batches come in three layouts:

    - ``[T]`` or ``[B, T]`` whole episodes (``env.rollout(T)``, the training
      cycle): returned as they are.
    - ``[B, F]``: ``F`` consecutive frames of each of ``B`` envs, as a TorchRL
      collector yields them; an episode ends at a frame whose ``done_key`` is
      set and may straddle two batches.
    - ``[N]``: flattened frames (``batch.reshape(-1)``) with the collector's
      ``trajectory_key`` (one id per episode). Without the ids the envs'
      episodes cannot be told apart: such a batch with an episode end before
      its last frame raises.

    - ``[E, T]`` (or ``[T]``) episodes padded with a ``mask_key`` of their
      valid steps (a ``trajs_per_batch`` collector's batches, the training
      cycle's episodes that ended early): returned as they are.

    Unfinished episodes wait (per trajectory id, else per env row) until the
    batch that finishes them. Data without ``done_key``, or without any done
    and without trajectory ids (``env.rollout(T)`` shorter than the env's time
    limit), is taken as whole episodes of its last dimension. The assembled
    episodes are stacked as ``[E, T]``; episodes of different lengths (an env
    that terminates early) are padded to the longest with a ``mask_key`` of
    their valid steps (:func:`pad_episodes`), episodes of one length come
    without a mask. Unfinished fragments are not part of any state dict: a
    checkpoint taken between two batches of a straddling episode loses that
    episode.

    Keyword Args:
        done_key (NestedKey, optional): the end-of-episode flag. Defaults to
            ``("next", "done")``.
        trajectory_key (NestedKey, optional): the collector's episode ids.
            Defaults to ``("collector", "traj_ids")``.
        mask_key (NestedKey, optional): the valid steps of padded episodes.
            Defaults to ``("collector", "mask")``.

    Examples:
        >>> from torchrl_hgg.testing import make_point_env
        >>> env = make_point_env(num_envs=2, seed=0)  # 20-step episodes
        >>> frames = env.rollout(30, break_when_any_done=False)  # [2, 30]: 1.5 episodes per env
        >>> assembler = EpisodeAssembler()
        >>> assembler(frames[:, :25]).batch_size  # the first episode of each env
        torch.Size([2, 20])
        >>> assembler(frames[:, 25:]) is None  # the second ones are not over yet
        True
        >>> frames["next", "done"][0, 4] = True  # env 0's episode ends after 5 steps
        >>> episodes = EpisodeAssembler()(frames[:, :25])
        >>> episodes.batch_size, episodes["collector", "mask"].sum(-1)
        (torch.Size([3, 20]), tensor([ 5, 15, 20]))
    """

    def __init__(
        self,
        *,
        done_key: NestedKey = ("next", "done"),
        trajectory_key: NestedKey = ("collector", "traj_ids"),
        mask_key: NestedKey = MASK_KEY,
    ):
        self.done_key = unravel_key(done_key)
        self.trajectory_key = unravel_key(trajectory_key)
        self.mask_key = unravel_key(mask_key)
        self._pending: dict = {}

    def _check_finished(self, episodes: TensorDictBase) -> None:
        """Padded episodes must each end: with done at their last valid step, or full length.

        A ``split_trajs`` collector batch pads the pieces of episodes it cut at
        the batch's edge; taken as whole, each piece would be an episode.
        """
        done = episodes.get(self.done_key, None)
        if done is None:
            return
        lengths = _mask_lengths(episodes.get(self.mask_key), self.mask_key)
        done = done.reshape(*episodes.batch_size, -1).any(-1)
        ended = done[torch.arange(len(lengths), device=done.device), lengths - 1]
        unfinished = ~ended & (lengths < episodes.shape[1])
        if bool(unfinished.any()):
            row = int(unfinished.nonzero()[0, 0])
            raise ValueError(
                f"padded episode {row} ends after {int(lengths[row])} of {episodes.shape[1]} "
                f"steps without {self.done_key}: it is a piece of an episode (a split_trajs "
                "collector batch cuts episodes at its edge). Collect whole trajectories "
                "(Collector(..., trajs_per_batch=...)) or pass unsplit [B, frames] batches."
            )

    def __call__(self, data: TensorDictBase) -> TensorDictBase | None:
        """Whole episodes ``[E, T]`` completed by ``data``, or ``None`` if it completes none."""
        if not isinstance(data, TensorDictBase):
            raise ValueError(f"expected a tensordict of transitions, got {type(data).__name__}.")
        if data.batch_dims not in (1, 2):
            raise ValueError(
                f"expected transitions of batch size [T], [B, T] or [N], got "
                f"{tuple(data.batch_size)}."
            )
        if data.get(self.mask_key, None) is not None:
            episodes = data if data.batch_dims == 2 else data.unsqueeze(0)
            self._check_finished(episodes)
            return episodes
        done = data.get(self.done_key, None)
        if done is None:
            return data if data.batch_dims == 2 else data.unsqueeze(0)
        done = done.reshape(*data.batch_size, -1).any(-1)
        ids = data.get(self.trajectory_key, None)
        whole = bool(done[..., -1].all()) and not bool(done[..., :-1].any())
        # A rollout shorter than the env's time limit has no done at all; a collector's
        # batch (which carries trajectory ids) may not either, and waits for its end.
        rollout = ids is None and not bool(done.any())
        if not self._pending and (whole or rollout):
            return data if data.batch_dims == 2 else data.unsqueeze(0)
        if data.batch_dims == 1 and ids is None and bool(done[:-1].any()):
            raise ValueError(
                f"a flattened batch of {data.shape[0]} frames has episode ends inside it but no "
                f"{self.trajectory_key} to tell its envs' episodes apart: pass the collector's "
                "batch as [B, frames] (before reshape(-1)) or keep its trajectory ids."
            )
        if data.batch_dims == 1 and ids is not None:
            pieces = self._group_by_trajectory(data, done, ids)
        else:
            rows = data if data.batch_dims == 2 else data.unsqueeze(0)
            done = done if data.batch_dims == 2 else done.unsqueeze(0)
            pieces = [(("row", b), rows[b], done[b]) for b in range(rows.shape[0])]
        episodes = []
        for key, frames, frames_done in pieces:
            episodes += self._cut(key, frames, frames_done)
        if not episodes:
            return None
        if len({episode.shape[0] for episode in episodes}) > 1:
            return pad_episodes(episodes, mask_key=self.mask_key)
        return torch.stack(episodes)

    def _group_by_trajectory(self, data, done, ids):
        ids = ids.reshape(-1)
        # In order of first appearance, each id once.
        order = dict.fromkeys(torch.unique_consecutive(ids).tolist())
        pieces = []
        for trajectory in order:
            mask = ids == trajectory
            pieces.append((("trajectory", trajectory), data[mask], done[mask]))
        return pieces

    def _cut(self, key, frames: TensorDictBase, done: torch.Tensor) -> list[TensorDictBase]:
        pending = self._pending.pop(key, None)
        if pending is not None:
            frames = torch.cat([pending[0], frames])
            done = torch.cat([pending[1], done])
        ends = (done.nonzero().squeeze(-1) + 1).tolist()
        starts = [0, *ends][: len(ends)]
        episodes = [frames[start:end] for start, end in zip(starts, ends, strict=True)]
        tail = ends[-1] if ends else 0
        if tail < frames.shape[0]:
            self._pending[key] = (frames[tail:], done[tail:])
        return episodes
