"""Trajectory-major replay with hindsight relabelling and energy-based prioritisation.

Whole episodes are stored as rows of a ``[capacity, T]`` tensordict, so "a later
step of the same trajectory" is an index along the second dimension and can never
leak into a neighbouring episode (or into another env's episode of the same
batched rollout). :class:`HERSampler` draws ``(trajectory, step)`` pairs and the
relabelled goals and rewards in a handful of vectorised tensor operations.
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import Sampler, Storage

from torchrl_hgg._validation import Choice, check_positive_int, check_unit
from torchrl_hgg.energy import TrajectoryEnergy
from torchrl_hgg.episodes import (
    MASK_KEY,
    EpisodeAssembler,
    _mask_lengths,
    episode_lengths,
    pad_episodes,
)

RewardFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class HERStrategy(Choice):
    """Which achieved goal replaces the desired goal of a relabelled transition.

    ``"future"``: the goal achieved after a uniformly drawn step ``t' in {t+1, ..., T}``
    of the same trajectory (Andrychowicz et al. 2017, the HGG backbone);
    ``"final"``: the last achieved goal of the trajectory. ``T`` is each
    episode's own length where episodes end early.
    """

    FUTURE = "future"
    FINAL = "final"


class Prioritization(Choice):
    """How trajectories are drawn: ``"none"`` (uniformly over transitions) or
    ``"energy"`` (proportionally to the trajectory energy, Zhao & Tresp 2018)."""

    NONE = "none"
    ENERGY = "energy"


class HERSampler(Sampler):
    """Samples transitions of stored episodes and relabels their goals in hindsight.

    Reference: Andrychowicz et al., "Hindsight Experience Replay", NeurIPS 2017;
    the backbone of Ren et al., "Exploration via Hindsight Goal Generation",
    NeurIPS 2019. Works on a storage whose items are whole episodes (a
    ``[capacity, T]`` tensordict, see :class:`TrajectoryReplayBuffer`). Rows
    whose ``done_key`` is set before their last step (collector batches that
    straddle episodes, stored as they come) are refused at the first sample
    after they were written, as is a storage of single transitions: their
    relabelled goals would come from other episodes.

    Each sample is a pair ``(trajectory, t)``: the trajectory is drawn uniformly
    (or, with ``prioritization="energy"``, proportionally to its
    :class:`TrajectoryEnergy`) among the stored ones and ``t`` uniformly in
    ``0 .. T-1``. With probability ``her_ratio`` its desired goal is replaced by
    the goal the same trajectory achieved at a later step:
    ``("next", achieved_goal)`` at an index ``t''`` drawn uniformly in
    ``t .. T-1`` (``"future"``; i.e. ``ag_{t'}`` with ``t' in t+1 .. T``, never the
    current ``ag_t``), or at ``T-1`` (``"final"``). The reward
    ``reward_fn(("next", achieved_goal), desired_goal)`` is recomputed for the
    whole batch in one call.

    Episodes that end early are stored padded to ``T`` with a ``mask_key`` of
    their valid steps (see :class:`TrajectoryReplayBuffer`). Then every
    episode has its own length ``T_i``: ``(trajectory, t)`` is drawn uniformly
    among the valid transitions (with ``"energy"``: the trajectory by its
    energy, ``t`` uniformly in ``0 .. T_i-1``), ``t''`` in ``t .. T_i-1``
    (``"future"``) or ``T_i-1`` (``"final"``), and the energy counts valid
    steps only. A row may end with done at its last valid step. While every
    stored episode has all ``T`` steps (no mask stored, or an all-true one)
    the draws are those of a storage of fixed-length episodes, bit for bit.

    The sampler returns the indices and, as sample info, the relabelled
    ``desired_goal``, ``("next", desired_goal)`` and reward;
    :class:`~torchrl.data.TensorDictReplayBuffer` writes that info over the
    stored values in the sampled batch. Energies of new trajectories are computed
    once, at the first sample after they were written.

    Why not :class:`torchrl.data.HERReplayBuffer` (torchrl 0.14): its future
    goals may be the current step's achieved goal, where HGG and the HER
    baselines draw from steps ``t+1 .. T``; it reads the interleaved episodes of
    a multi-env batch as one episode; it fails once its storage is full and is
    extended by a batch; its storage is 1-D; and it has no per-trajectory
    energy prioritisation. A trajectory-major storage with this sampler has
    none of those problems, and collector batches are cut into whole episodes
    first (:class:`~torchrl_hgg.episodes.EpisodeAssembler`).

    Args:
        reward_fn (callable): vectorised ``reward_fn(achieved_goal, desired_goal)``
            over any leading shape (see :func:`torchrl_hgg.make_reward_fn`).

    Keyword Args:
        her_ratio (float, optional): probability of relabelling a transition.
            Defaults to ``0.8``.
        strategy (HERStrategy or str, optional): ``"future"`` or ``"final"``.
            Defaults to ``"future"``.
        prioritization (Prioritization or str, optional): ``"none"`` or
            ``"energy"``. Defaults to ``"none"`` (the HGG authors' code turns
            ``"energy"`` on for their "+EBP" runs).
        energy_fn (TrajectoryEnergy, optional): energy of ``[N, T, D]`` achieved
            goals, used when ``prioritization="energy"``; called with
            ``mask=`` (the ``[N, T]`` valid steps) where the storage holds a
            mask. Defaults to ``TrajectoryEnergy()`` (Fetch constants).
        achieved_goal_key (NestedKey, optional): Defaults to ``"achieved_goal"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        reward_key (NestedKey, optional): Defaults to ``("next", "reward")``.
        done_key (NestedKey, optional): the end-of-episode flag; rows without
            it are taken as whole episodes. Defaults to ``("next", "done")``.
        mask_key (NestedKey, optional): the valid steps of episodes padded to
            ``T``. Defaults to ``("collector", "mask")``, TorchRL's.
        terminal_success_fn (callable, optional): for envs that end an episode
            when its goal is reached (PointMaze with ``continuing_task=False``):
            ``success_fn(achieved_goal, desired_goal)``, from which every sampled
            transition's ``terminated_key`` is recomputed against its own
            (relabelled) goal, so that no target bootstraps past a goal it
            reached and every other one does. Defaults to ``None``: the stored
            flags, which name the env's own goal.
        terminated_key (NestedKey, optional): Defaults to ``("next", "terminated")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> reward_fn = lambda ag, g: -(ag - g).norm(dim=-1).gt(0.1).float()
        >>> T = 5
        >>> ag = torch.arange(T + 1.0).unsqueeze(-1)  # the goal achieved at step t is t
        >>> episode = TensorDict(
        ...     {"observation": torch.zeros(T, 1), "achieved_goal": ag[:-1],
        ...      "desired_goal": torch.full((T, 1), -1.0), "action": torch.zeros(T, 1),
        ...      "next": {"observation": torch.zeros(T, 1), "achieved_goal": ag[1:],
        ...               "desired_goal": torch.full((T, 1), -1.0), "reward": -torch.ones(T, 1)}},
        ...     batch_size=[T])
        >>> buffer = TrajectoryReplayBuffer(
        ...     sampler=HERSampler(reward_fn, her_ratio=1.0), capacity=10, batch_size=64)
        >>> buffer.extend(episode)
        tensor([0])
        >>> batch = buffer.sample()
        >>> step, goal = batch["index"][:, 1], batch["desired_goal"].squeeze(-1)
        >>> bool((goal > step).all()), bool((goal <= T).all())
        (True, True)
        >>> bool((batch["next", "reward"].squeeze(-1) == -(goal != step + 1).float()).all())
        True
    """

    def __init__(
        self,
        reward_fn: RewardFn,
        *,
        her_ratio: float = 0.8,
        strategy: HERStrategy | str = HERStrategy.FUTURE,
        prioritization: Prioritization | str = Prioritization.NONE,
        energy_fn: TrajectoryEnergy | None = None,
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
        reward_key: NestedKey = ("next", "reward"),
        done_key: NestedKey = ("next", "done"),
        mask_key: NestedKey = MASK_KEY,
        terminal_success_fn: Callable | None = None,
        terminated_key: NestedKey = ("next", "terminated"),
    ):
        if not callable(reward_fn):
            raise ValueError(f"reward_fn must be callable, got {reward_fn!r}.")
        if terminal_success_fn is not None and not callable(terminal_success_fn):
            raise ValueError(
                f"terminal_success_fn must be callable or None, got {terminal_success_fn!r}."
            )
        self.terminal_success_fn = terminal_success_fn
        self.terminated_key = unravel_key(terminated_key)
        self.reward_fn = reward_fn
        self.her_ratio = check_unit("her_ratio", her_ratio)
        self.strategy = HERStrategy.parse(strategy, "strategy")
        self.prioritization = Prioritization.parse(prioritization, "prioritization")
        if energy_fn is not None and not callable(energy_fn):
            raise ValueError(f"energy_fn must be callable, got {energy_fn!r}.")
        if energy_fn is None and self.prioritization is Prioritization.ENERGY:
            energy_fn = TrajectoryEnergy()
        self.energy_fn = energy_fn
        self.achieved_goal_key = unravel_key(achieved_goal_key)
        self.next_achieved_goal_key = unravel_key(("next", achieved_goal_key))
        self.desired_goal_key = unravel_key(desired_goal_key)
        self.next_desired_goal_key = unravel_key(("next", desired_goal_key))
        self.reward_key = unravel_key(reward_key)
        self.done_key = unravel_key(done_key)
        self.mask_key = unravel_key(mask_key)
        self._energy: torch.Tensor | None = None
        self._pending: list[torch.Tensor] = []
        # Rows written since their episode ends were checked; None: every stored row.
        self._unchecked: list[torch.Tensor] | None = None
        # Valid steps of every row where the storage holds a mask, and whether all are T.
        self._lengths: torch.Tensor | None = None
        self._full = True
        self._minibatches = 1

    # Writes only record which rows changed: the energies are computed and the
    # episode ends checked from the storage at the next sample, once per write,
    # in one vectorised call each.
    def add(self, index: int) -> None:
        self.extend(index)

    def extend(self, index: torch.Tensor) -> None:
        rows = torch.as_tensor(index).reshape(-1)
        if self.prioritization is Prioritization.ENERGY:  # else nothing reads them: no growth
            self._pending.append(rows)
        if self._unchecked is not None:
            self._unchecked.append(rows)

    @staticmethod
    def _leaf(storage: Storage, key: NestedKey) -> torch.Tensor:
        # The whole [capacity, T] leaf: reading it directly avoids slicing every
        # stored key on each minibatch; rows past len(storage) are never indexed.
        return storage._storage.get(key)

    def _check_storage(self, storage: Storage) -> int:
        if len(storage) == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        if storage.ndim != 1 or storage._storage.batch_dims != 2:
            raise RuntimeError(
                "HERSampler needs a storage of whole episodes: ndim=1 with items of batch "
                f"size [T], got ndim={storage.ndim} and stored batch size "
                f"{tuple(storage._storage.batch_size)}; in a storage of single transitions the "
                "episodes cannot be told apart. Use TrajectoryReplayBuffer, whose extend cuts "
                "collector batches into whole episodes."
            )
        return storage._storage.shape[1]

    def _check_whole_episodes(self, storage: Storage, num_stored: int) -> None:
        """Raises if a row written since the last check ends an episode before its last
        valid step; reads those rows' valid lengths where the storage holds a mask."""
        mask = storage._storage.get(self.mask_key, None)
        if mask is None:
            self._lengths, self._full = None, True
        elif self._lengths is None:
            # The mask is new to this sampler: every row's lengths are read.
            self._lengths = torch.empty(storage.max_size, dtype=torch.long, device=mask.device)
            self._unchecked = None
        if self._unchecked == []:
            return
        if self._unchecked is None:
            rows = torch.arange(num_stored)
        else:
            rows = torch.cat(self._unchecked).unique()
            rows = rows[rows < num_stored]
        lengths = None
        if mask is not None:
            rows = rows.to(mask.device)
            lengths = _mask_lengths(mask[rows], self.mask_key, rows=rows)
            self._lengths[rows] = lengths
            self._full = bool((self._lengths[:num_stored] == mask.shape[1]).all())
        done = storage._storage.get(self.done_key, None)
        if done is not None:
            rows = rows.to(done.device)
            ends = done[rows].reshape(rows.numel(), done.shape[1], -1).any(-1)
            if lengths is None:
                ends = ends[:, :-1]
            else:
                steps = torch.arange(done.shape[1], device=done.device)
                ends = ends & (steps < lengths.to(done.device)[:, None] - 1)
            early = ends.any(-1)
            if early.any():
                first = int(early.nonzero()[0, 0])
                raise RuntimeError(
                    f"{int(early.sum())} stored row(s) hold more than one episode (row "
                    f"{int(rows[first])} has a done flag at step {int(ends[first].nonzero()[0, 0])}"
                    f" of its {done.shape[1]}, before its last valid one): HERSampler relabels "
                    "with goals of a row's later steps, which would come from the next episode. "
                    "Store collector batches with TrajectoryReplayBuffer, whose extend cuts them "
                    "into whole episodes, or extend with whole episodes, one per row."
                )
        self._unchecked = []

    def _refresh_energy(self, storage: Storage, num_stored: int) -> torch.Tensor:
        capacity = storage.max_size
        ag = self._leaf(storage, self.achieved_goal_key)
        if self._energy is None or self._energy.numel() != capacity:
            self._energy = torch.zeros(capacity, dtype=torch.float64, device=ag.device)
            self._pending = [torch.arange(num_stored)]
        if self._pending:
            rows = torch.cat(self._pending).unique().to(ag.device)
            rows = rows[rows < num_stored]
            next_ag = self._leaf(storage, self.next_achieved_goal_key)
            mask = storage._storage.get(self.mask_key, None)
            if mask is None:
                energy = self.energy_fn(ag[rows], next_ag[rows])
            else:
                energy = self.energy_fn(ag[rows], next_ag[rows], mask=mask[rows])
            self._energy[rows] = energy.double()
            self._pending = []
        return self._energy[:num_stored]

    def _draw_trajectories(self, storage: Storage, num_stored: int, batch_size: int, device):
        if self.prioritization is Prioritization.ENERGY:
            energy = self._refresh_energy(storage, num_stored)
            # With no energy anywhere (nothing moved yet), proportional sampling is
            # undefined: fall back to uniform.
            if energy.sum() > 0:
                return torch.multinomial(energy, batch_size, replacement=True, generator=self._rng)
        return torch.randint(num_stored, (batch_size,), generator=self._rng, device=device)

    def _draw(
        self,
        storage: Storage,
        num_stored: int,
        horizon: int,
        batch_size: int,
        device,
        lengths: torch.Tensor | None = None,
    ):
        """One minibatch's random numbers, in the order every sample has drawn them.

        ``lengths`` (the stored rows' valid steps) only where some episode is shorter than T.
        """
        if lengths is None:
            trajectory = self._draw_trajectories(storage, num_stored, batch_size, device)
            step = torch.randint(horizon, (batch_size,), generator=self._rng, device=device)
        else:
            trajectory, step = self._draw_valid_steps(storage, num_stored, lengths, batch_size)
        return (trajectory, step, *self._draw_relabelling(step.shape, device))

    def _draw_valid_steps(self, storage: Storage, num_stored: int, lengths, batch_size: int):
        device = lengths.device
        if self.prioritization is Prioritization.ENERGY:
            energy = self._refresh_energy(storage, num_stored)
            if energy.sum() > 0:
                trajectory = torch.multinomial(
                    energy, batch_size, replacement=True, generator=self._rng
                )
                own = lengths[trajectory]
                step = (torch.rand(batch_size, generator=self._rng, device=device) * own).long()
                # float rounding of rand * n can reach n.
                return trajectory, torch.minimum(step, own - 1)
        # Uniform over the valid transitions, as draws over fixed-length rows are: an
        # index into all of them, then the row that holds it.
        ends = lengths.cumsum(0)
        flat = torch.randint(int(ends[-1]), (batch_size,), generator=self._rng, device=device)
        trajectory = torch.searchsorted(ends, flat, right=True)
        return trajectory, flat - (ends[trajectory] - lengths[trajectory])

    def _draw_relabelling(self, shape: torch.Size, device):
        relabel = torch.rand(shape, generator=self._rng, device=device) < self.her_ratio
        if self.strategy is HERStrategy.FINAL:
            return relabel, None
        return relabel, torch.rand(shape, generator=self._rng, device=device)

    @staticmethod
    def _goal_steps(
        step: torch.Tensor, offset: torch.Tensor | None, horizon: int | torch.Tensor
    ) -> torch.Tensor:
        """``t''`` of each sample; ``horizon`` is T, or each sample's episode length."""
        if isinstance(horizon, torch.Tensor):
            if offset is None:
                return horizon - 1
            offset = (offset * (horizon - step)).long()
            return torch.minimum(step + offset, horizon - 1)
        if offset is None:  # "final"
            return torch.full_like(step, horizon - 1)
        offset = (offset * (horizon - step)).long()
        # float rounding of rand * n can reach n: keep t'' <= T - 1.
        return (step + offset).clamp_(max=horizon - 1)

    def _relabel(
        self,
        trajectory: torch.Tensor,
        step: torch.Tensor,
        relabel: torch.Tensor,
        offset: torch.Tensor | None,
        horizon: int | torch.Tensor,
        next_achieved: torch.Tensor,
        desired: torch.Tensor,
        reward_shape: torch.Size,
    ) -> dict:
        goal = desired[trajectory, step]
        future = next_achieved[trajectory, self._goal_steps(step, offset, horizon)]
        goal = torch.where(relabel.unsqueeze(-1), future, goal)
        reward = self.reward_fn(next_achieved[trajectory, step], goal)
        reward = reward.reshape(step.shape + reward_shape)
        info = {
            self.desired_goal_key: goal,
            self.next_desired_goal_key: goal,
            self.reward_key: reward,
        }
        if self.terminal_success_fn is not None:
            reached = self.terminal_success_fn(next_achieved[trajectory, step], goal)
            info[self.terminated_key] = reached.reshape(step.shape + reward_shape).bool()
        return info

    def sample(self, storage: Storage, batch_size: int) -> tuple[tuple[torch.Tensor, ...], dict]:
        check_positive_int("batch_size", batch_size)
        horizon = self._check_storage(storage)
        num_stored = len(storage)
        self._check_whole_episodes(storage, num_stored)
        lengths = None if self._full else self._lengths[:num_stored]
        next_achieved = self._leaf(storage, self.next_achieved_goal_key)
        desired = self._leaf(storage, self.desired_goal_key)
        reward_shape = self._leaf(storage, self.reward_key).shape[2:]
        device = next_achieved.device
        if batch_size % self._minibatches:
            raise ValueError(
                f"batch_size={batch_size} does not split into {self._minibatches} minibatches."
            )
        size = batch_size // self._minibatches
        draws = [
            self._draw(storage, num_stored, horizon, size, device, lengths)
            for _ in range(self._minibatches)
        ]
        if len(draws) == 1:
            (draw,) = draws
        else:
            draw = [
                None if parts[0] is None else torch.cat(parts) for parts in zip(*draws, strict=True)
            ]
        trajectory, step, relabel, offset = draw
        ends = horizon if lengths is None else lengths[trajectory]
        info = self._relabel(
            trajectory, step, relabel, offset, ends, next_achieved, desired, reward_shape
        )
        return (trajectory, step), info

    @contextlib.contextmanager
    def _in_minibatches(self, count: int):
        """Within it, a sample of ``count * b`` transitions draws its random numbers
        as ``count`` successive samples of ``b`` would: it is their concatenation.
        The gathers and the reward then run once for all of them."""
        self._minibatches = count
        try:
            yield
        finally:
            self._minibatches = 1

    def relabel(self, episodes: TensorDictBase) -> TensorDictBase:
        """All transitions of ``[B, T]`` (or ``[T]``) episodes, flattened and relabelled.

        Every transition appears once, its goal relabelled with probability
        ``her_ratio`` as in :meth:`sample`. This is how the HER baselines feed the
        observation and goal normalisers from each new batch of episodes.
        Episodes padded with a ``mask_key`` give their valid transitions alone,
        relabelled within their own length.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> sampler = HERSampler(lambda ag, g: torch.zeros(ag.shape[:-1]), her_ratio=1.0)
            >>> ag = torch.arange(4.0).reshape(1, 4, 1)
            >>> episodes = TensorDict({"desired_goal": -torch.ones(1, 3, 1),
            ...     "next": {"achieved_goal": ag[:, 1:], "reward": torch.zeros(1, 3, 1)}}, [1, 3])
            >>> out = sampler.relabel(episodes)
            >>> out.batch_size, bool((out["desired_goal"] >= 1).all())
            (torch.Size([3]), True)
        """
        if episodes.batch_dims == 1:
            episodes = episodes.unsqueeze(0)
        if episodes.batch_dims != 2:
            raise ValueError(
                f"relabel expects episodes of batch size [B, T] or [T], got {tuple(episodes.batch_size)}."
            )
        num_episodes, horizon = episodes.batch_size
        next_achieved = episodes.get(self.next_achieved_goal_key)
        mask = episodes.get(self.mask_key, None)
        if mask is None:
            ends = horizon
            trajectory = torch.arange(num_episodes, device=next_achieved.device).repeat_interleave(
                horizon
            )
            step = torch.arange(horizon, device=next_achieved.device).repeat(num_episodes)
            out = episodes.reshape(-1).clone(False)
        else:
            lengths = episode_lengths(episodes, mask_key=self.mask_key).to(next_achieved.device)
            trajectory, step = mask.to(next_achieved.device).nonzero(as_tuple=True)
            ends = lengths[trajectory]
            out = episodes[mask]
        info = self._relabel(
            trajectory,
            step,
            *self._draw_relabelling(step.shape, next_achieved.device),
            ends,
            next_achieved,
            episodes.get(self.desired_goal_key),
            episodes.get(self.reward_key).shape[2:],
        )
        for key, value in info.items():
            out.set(key, value)
        return out

    def _empty(self) -> None:
        self._energy = None
        self._pending = []
        self._unchecked = None
        self._lengths, self._full = None, True

    def state_dict(self) -> dict[str, Any]:
        return {"energy": self._energy, "pending": list(self._pending)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._energy = state_dict["energy"]
        self._pending = list(state_dict["pending"])
        # The storage it comes with is checked, and its lengths read, once, at the next sample.
        self._unchecked = None
        self._lengths, self._full = None, True

    def dumps(self, path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path / "her_sampler.pt")

    def loads(self, path) -> None:
        self.load_state_dict(torch.load(Path(path) / "her_sampler.pt"))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(her_ratio={self.her_ratio}, strategy={self.strategy.value!r},"
            f" prioritization={self.prioritization.value!r}, energy_fn={self.energy_fn!r})"
        )


class _EpisodeStorage(LazyTensorStorage):
    """A :class:`~torchrl.data.LazyTensorStorage` of ``[capacity, T]`` episodes whose
    ``(trajectory, step)`` reads gather each leaf with one ``index_select``.

    The same rows as the parent's ``storage[:len][trajectory, step]``, about
    three times faster for a minibatch: a two-tensor advanced index per leaf
    and the slice to the filled rows are what a HER minibatch paid most for.
    Such a read gathers only the leaves in ``read_keys`` (all when ``None``)
    and none in ``skip_keys``: each leaf is a random gather over the whole
    storage, the largest cost of a minibatch.
    """

    read_keys: list | None = None
    skip_keys: tuple = ()

    def get(self, index):
        if not (isinstance(index, tuple) and len(index) == 2 and self.initialized):
            return super().get(index)
        trajectory, step = index
        if trajectory.numel() and int(trajectory.max()) >= len(self):
            raise IndexError(
                f"trajectory index {int(trajectory.max())} is out of range for a storage "
                f"holding {len(self)} episodes."
            )
        flat = trajectory * self._storage.shape[1] + step
        stored = self._storage
        if self.read_keys is not None:
            stored = stored.select(*self.read_keys, strict=False)
        if self.skip_keys:
            stored = stored.exclude(*self.skip_keys)
        return stored.apply(
            lambda leaf: leaf.flatten(0, 1).index_select(0, flat), batch_size=flat.shape
        )


class TrajectoryReplayBuffer(TensorDictReplayBuffer):
    """A FIFO replay buffer of whole episodes, sampled transition-wise.

    The storage is a :class:`~torchrl.data.LazyTensorStorage` of ``capacity``
    episodes, each a tensordict of batch size ``[T]`` as returned by
    ``env.rollout(T, break_when_any_done=False)``; :meth:`extend` takes one episode
    ``[T]`` or a batch ``[B, T]`` (one per env of a batched rollout), or a
    collector's batches (``[B, frames]`` or flattened), which it cuts into whole
    episodes, and overwrites the oldest episodes once the buffer is full.

    ``T`` is the longest episode: ``horizon`` (the env's time limit), else
    the length of the first episodes written. Episodes that end early (an env
    that terminates on success) are stored zero-padded to ``T`` with a
    boolean ``mask_key`` of their valid steps, the layout of TorchRL's
    ``trajs_per_batch`` collectors, whose batches go in as they are; shorter
    episodes without a mask must end with done (what
    :class:`~torchrl_hgg.episodes.EpisodeAssembler` cuts). The mask is stored
    from the first episode shorter than ``T`` on: a buffer of fixed-length
    episodes stores, samples and saves exactly what it always has.
    Sampling is delegated to the sampler, typically a :class:`HERSampler`, whose
    relabelled goals and rewards end up in the sampled batch (together with the
    ``"index"`` of each transition as ``(trajectory, step)``).

    Keyword Args:
        sampler (Sampler): e.g. ``HERSampler(reward_fn)``.
        capacity (int, optional): number of episodes kept. Defaults to ``10_000``.
        batch_size (int, optional): default minibatch size. Defaults to ``256``.
        device (torch.device or str, optional): device of the storage.
            Defaults to ``"cpu"``.
        sample_keys (list of NestedKey, optional): the stored keys a minibatch
            carries, besides the sampler's relabelled ones and ``"index"``
            (e.g. what the loss reads). Defaults to ``None``: every stored key.
            Fewer keys read faster, and the values are the same.
        horizon (int, optional): ``T``, the longest episode stored (the env's
            time limit). Defaults to ``None``: the length of the first
            episodes written.
        mask_key (NestedKey, optional): the valid steps of padded episodes,
            the sampler's ``mask_key``. Defaults to ``("collector", "mask")``.
        **kwargs: passed to :class:`~torchrl.data.TensorDictReplayBuffer`
            (``transform``, ``prefetch``...).

    Examples:
        >>> import torch
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> env = make_point_env(num_envs=3, seed=0)
        >>> buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), capacity=4)
        >>> buffer.extend(env.rollout(20, break_when_any_done=False))
        tensor([0, 1, 2])
        >>> buffer.extend(env.rollout(20, break_when_any_done=False))  # wraps: FIFO
        tensor([3, 0, 1])
        >>> len(buffer), buffer.sample(32).batch_size
        (4, torch.Size([32]))

        Episodes that end early are padded to ``T`` with their mask:

        >>> buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), horizon=20)
        >>> episodes = env.rollout(20, break_when_any_done=False)
        >>> short = episodes[:2, :10]  # as if two episodes had ended after 10 steps
        >>> short["next", "done"][:, -1] = True
        >>> buffer.extend(short), buffer.extend(episodes[2:])
        (tensor([0, 1]), tensor([2]))
        >>> lengths = buffer[:]["collector", "mask"].sum(-1)
        >>> lengths, buffer.num_transitions
        (tensor([10, 10, 20]), 40)
        >>> index = buffer.sample(64)["index"]  # valid steps only
        >>> bool((index[:, 1] < lengths[index[:, 0]]).all())
        True
    """

    def __init__(
        self,
        *,
        sampler: Sampler,
        capacity: int = 10_000,
        batch_size: int = 256,
        device: torch.device | str = "cpu",
        sample_keys: list[NestedKey] | None = None,
        horizon: int | None = None,
        mask_key: NestedKey = MASK_KEY,
        **kwargs,
    ):
        self.capacity = check_positive_int("capacity", capacity)
        check_positive_int("batch_size", batch_size)
        self.horizon = None if horizon is None else check_positive_int("horizon", horizon)
        if not isinstance(sampler, Sampler):
            raise ValueError(f"sampler must be a torchrl Sampler, got {sampler!r}.")
        self.mask_key = unravel_key(mask_key)
        if isinstance(sampler, HERSampler) and sampler.mask_key != self.mask_key:
            raise ValueError(
                f"the buffer pads episodes with mask_key={self.mask_key!r} but its HERSampler "
                f"reads mask_key={sampler.mask_key!r}: pass the same mask_key to both."
            )
        self._assembler = EpisodeAssembler(mask_key=self.mask_key)
        storage = _EpisodeStorage(capacity, device=device)
        if sample_keys is not None:
            storage.read_keys = [unravel_key(key) for key in sample_keys]
        if isinstance(sampler, HERSampler):
            # The sampler's relabelled values replace these in every minibatch.
            storage.skip_keys = (
                sampler.desired_goal_key,
                sampler.next_desired_goal_key,
                sampler.reward_key,
            )
        super().__init__(storage=storage, sampler=sampler, batch_size=batch_size, **kwargs)

    def extend(self, tensordicts: TensorDictBase, **kwargs) -> torch.Tensor:
        """Stores the whole episodes in ``tensordicts`` and returns their rows.

        Whole episodes ``[T]`` / ``[B, T]`` go in as they are; collector
        batches ``[B, frames]`` and flattened ones ``[N]`` are cut into
        episodes at ``("next", "done")`` by an
        :class:`~torchrl_hgg.episodes.EpisodeAssembler`, unfinished episodes
        waiting for the batch that ends them (so no goal is ever relabelled
        across an episode boundary). Episodes shorter than ``T`` (padded with
        their ``mask_key``, or ending with done) are padded to ``T``; an
        episode longer than ``T`` raises.
        """
        tensordicts = self._assembler(tensordicts)
        if tensordicts is None:
            return torch.zeros(0, dtype=torch.long)
        tensordicts = self._fit(tensordicts)
        # Writing more episodes than fit would hit the same rows twice in one
        # write: keep the newest ones, which FIFO would keep anyway.
        if tensordicts.shape[0] > self.capacity:
            tensordicts = tensordicts[-self.capacity :]
        return super().extend(tensordicts, **kwargs)

    def _fit(self, episodes: TensorDictBase) -> TensorDictBase:
        """``[E, T']`` episodes as rows of the ``[capacity, T]`` storage, padded and masked."""
        stored = self._storage._storage if self._storage.initialized else None
        if stored is not None:
            horizon = stored.shape[1]
        else:
            horizon = self.horizon or episodes.shape[1]
        masked = episodes.get(self.mask_key, None) is not None
        stored_mask = stored is not None and stored.get(self.mask_key, None) is not None
        if not (masked or stored_mask) and episodes.shape[1] == horizon:
            return episodes
        longest = int(episode_lengths(episodes, mask_key=self.mask_key).max())
        if longest > horizon:
            first = " (the length of the first episodes written)" if self.horizon is None else ""
            raise ValueError(
                f"an episode of {longest} steps is longer than the buffer's T={horizon}{first}: "
                "build the buffer with horizon=<the env's time limit>, the longest episode."
            )
        if not masked and episodes.shape[1] < horizon:
            done = episodes.get(self._assembler.done_key, None)
            if done is None or not bool(done[:, -1].reshape(done.shape[0], -1).any(-1).all()):
                raise ValueError(
                    f"episodes of {episodes.shape[1]} steps without a {self.mask_key} do not "
                    f"end with {self._assembler.done_key}, so they are not whole, and the buffer "
                    f"stores T={horizon} steps: roll out T steps, or mark the valid steps of "
                    f"padded episodes in {self.mask_key}."
                )
        episodes = pad_episodes(episodes, horizon, mask_key=self.mask_key)
        if episodes.get(self.mask_key, None) is None:
            if stored_mask:
                episodes.set(self.mask_key, torch.ones(episodes.shape, dtype=torch.bool))
        elif stored is not None and not stored_mask:
            # The first episode that ends early: the stored ones have all T steps.
            stored.set(
                self.mask_key,
                torch.ones(stored.shape, dtype=torch.bool, device=self._storage.device),
            )
        return episodes

    @property
    def num_transitions(self) -> int:
        """The number of stored transitions: valid steps of the stored episodes."""
        if not self._storage.initialized:
            return 0
        stored = self._storage._storage
        mask = stored.get(self.mask_key, None)
        if mask is None:
            return len(self) * stored.shape[1]
        return int(mask[: len(self)].sum())

    def state_dict(self) -> dict[str, Any]:
        """The buffer's state with only the filled rows of its preallocated storage.

        Plain tensors, containers and numbers: ``torch.load(weights_only=True)``
        reads it back. A 2-episode run no longer saves ``capacity`` episodes.
        """
        state = super().state_dict()
        storage = state["_storage"]
        if storage["initialized"]:
            filled = storage["_len"]
            storage["_storage"] = _resize_rows(
                storage["_storage"], filled, lambda value: value[:filled].clone()
            )
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        storage = dict(state_dict["_storage"])
        if storage["initialized"]:
            rows = storage["_storage"]
            missing = self.capacity - next(iter(rows.values())).shape[0]
            if missing < 0:
                raise ValueError(
                    f"the state holds {missing + self.capacity} episodes, more than this "
                    f"buffer's capacity={self.capacity}."
                )
            # Back to the preallocated layout, so that later writes land where they would have.
            storage["_storage"] = _resize_rows(
                rows,
                self.capacity,
                lambda value: torch.cat([value, value.new_zeros((missing, *value.shape[1:]))]),
            )
        super().load_state_dict({**state_dict, "_storage": storage})

    def sample_many(self, count: int, batch_size: int | None = None) -> TensorDictBase:
        """``count`` minibatches at once: a ``[count, batch_size]`` tensordict whose
        row ``i`` is what the ``i``-th of ``count`` successive :meth:`sample` calls
        would return, bit for bit, random stream included.

        With a :class:`HERSampler` (and no prefetch), the random numbers are drawn
        minibatch by minibatch as :meth:`sample` draws them, and the storage reads,
        relabelling and reward run once for all ``count``: the per-call work of a
        minibatch is paid once. This is what the training cycle's updates read.

        Args:
            count (int): how many minibatches.
            batch_size (int, optional): transitions per minibatch. Defaults to
                the buffer's ``batch_size``.

        Examples:
            >>> import torch
            >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
            >>> env = make_point_env(num_envs=3, seed=0)
            >>> buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), batch_size=8)
            >>> _ = buffer.extend(env.rollout(20, break_when_any_done=False))
            >>> _ = torch.manual_seed(0)
            >>> batches = buffer.sample_many(4)
            >>> _ = torch.manual_seed(0)
            >>> one_by_one = torch.stack([buffer.sample() for _ in range(4)])
            >>> batches.batch_size, bool((batches == one_by_one).all())
            (torch.Size([4, 8]), True)
        """
        count = check_positive_int("count", count)
        batch_size = check_positive_int(
            "batch_size", self._batch_size if batch_size is None else batch_size
        )
        if not isinstance(self._sampler, HERSampler) or self._prefetch:
            return torch.stack([self.sample(batch_size) for _ in range(count)])
        with self._sampler._in_minibatches(count), warnings.catch_warnings():
            # The one large sample differs from the buffer's batch_size on purpose.
            warnings.filterwarnings("ignore", message="Got conflicting batch_sizes")
            data = self.sample(count * batch_size)
        return data.reshape(count, batch_size)

    def add(self, data: TensorDictBase) -> int:
        if not isinstance(data, TensorDictBase) or data.batch_dims != 1:
            raise ValueError("add expects one episode: a tensordict of batch size [T].")
        return int(self.extend(data)[0])


def _resize_rows(state: dict, rows: int, resize) -> dict:
    """A tensordict state dict with ``resize`` applied to every entry and ``rows`` rows.

    The batch sizes live in the state dict's ``_metadata`` (one per nested
    tensordict); they follow the new number of rows.
    """
    out = copy.copy(state)
    for key, value in state.items():
        out[key] = resize(value)
    metadata = getattr(state, "_metadata", None)
    if metadata is not None:
        out._metadata = type(metadata)(
            (key, {**meta, "batch_size": torch.Size([rows, *meta["batch_size"][1:]])})
            for key, meta in metadata.items()
        )
    return out
