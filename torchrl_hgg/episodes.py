"""Whole episodes out of collector batches: what the trajectory buffer and the HGG pool store."""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key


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

    Unfinished episodes wait (per trajectory id, else per env row) until the
    batch that finishes them. Data without ``done_key``, or without any done
    and without trajectory ids (``env.rollout(T)`` shorter than the env's time
    limit), is taken as whole episodes of its last dimension. The assembled episodes are stacked as
    ``[E, T]``; they must all have the same length ``T`` (the tasks of this
    package never end early), and an episode of another length raises.
    Unfinished fragments are not part of any state dict: a checkpoint taken
    between two batches of a straddling episode loses that episode.

    Keyword Args:
        done_key (NestedKey, optional): the end-of-episode flag. Defaults to
            ``("next", "done")``.
        trajectory_key (NestedKey, optional): the collector's episode ids.
            Defaults to ``("collector", "traj_ids")``.

    Examples:
        >>> from torchrl_hgg.testing import make_point_env
        >>> env = make_point_env(num_envs=2, seed=0)  # 20-step episodes
        >>> frames = env.rollout(30, break_when_any_done=False)  # [2, 30]: 1.5 episodes per env
        >>> assembler = EpisodeAssembler()
        >>> assembler(frames[:, :25]).batch_size  # the first episode of each env
        torch.Size([2, 20])
        >>> assembler(frames[:, 25:]) is None  # the second ones are not over yet
        True
    """

    def __init__(
        self,
        *,
        done_key: NestedKey = ("next", "done"),
        trajectory_key: NestedKey = ("collector", "traj_ids"),
    ):
        self.done_key = unravel_key(done_key)
        self.trajectory_key = unravel_key(trajectory_key)
        self._pending: dict = {}

    def __call__(self, data: TensorDictBase) -> TensorDictBase | None:
        """Whole episodes ``[E, T]`` completed by ``data``, or ``None`` if it completes none."""
        if not isinstance(data, TensorDictBase):
            raise ValueError(f"expected a tensordict of transitions, got {type(data).__name__}.")
        if data.batch_dims not in (1, 2):
            raise ValueError(
                f"expected transitions of batch size [T], [B, T] or [N], got "
                f"{tuple(data.batch_size)}."
            )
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
        lengths = sorted({episode.shape[0] for episode in episodes})
        if len(lengths) > 1:
            raise ValueError(
                f"episodes of different lengths {lengths}: the trajectory storage needs one "
                "episode length (pad or drop the short episodes first)."
            )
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
