"""The training cycle of S stacked seeds: each seed's cycle, with the expensive calls shared.

:class:`~torchrl_hgg.cycle.TrainingCycle` per seed, for S independent runs of
one configuration in one process (issue #43). The env holds every seed's
envs seed-major (:func:`~torchrl_hgg.stacking.seed_blocks` seeds each block as
its single run), so one ``env.step`` steps an env of every seed, one policy
forward (:class:`~torchrl_hgg.stacking.StackedDDPG`) acts for all of them and
one update trains all of them, each on a minibatch of its own replay buffer.
Goal proposals stay one matching per seed (a
:class:`~torchrl_hgg.stacking.StackedProposers` behind the env's
:class:`~torchrl_hgg.transforms.HGGTransform`).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_hgg.cycle import (
    NormalizerData,
    Schedule,
    end_at_horizon,
    first_episodes,
    set_cycle_settings,
)
from torchrl_hgg.env_contract import check_goal_env
from torchrl_hgg.envs.make import check_terminal_observations, supports_partial_steps
from torchrl_hgg.episodes import MASK_KEY, _without, pad_episodes
from torchrl_hgg.replay import TrajectoryReplayBuffer
from torchrl_hgg.stacking import StackedDDPG, StackedHERExploration
from torchrl_hgg.transforms import check_goal_proposals


def _stack_seeds(samples: list[TensorDictBase]) -> TensorDictBase:
    """The seeds' samples as one ``[S, ...]`` tensordict, of the entries all of them hold (a
    buffer that stored episodes that ended early also returns their mask)."""
    common = set.intersection(*(set(sample.keys(True, True)) for sample in samples))
    return torch.stack([sample.select(*common) for sample in samples])


class _UniformActions(TensorDictModuleBase):
    """Warm-up actions: uniform in the bounds, from each seed's own generator."""

    def __init__(self, exploration: StackedHERExploration):
        super().__init__()
        self.exploration = exploration
        self.in_keys = []
        self.out_keys = [exploration.action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rows = tensordict.batch_size.numel()
        action = self.exploration.uniform(rows).reshape(*tensordict.batch_size, -1)
        tensordict.set(self.exploration.action_key, action.to(tensordict.device))
        return tensordict


class StackedTrainingCycle:
    """One training cycle of S stacked seeds, each as :class:`~torchrl_hgg.cycle.TrainingCycle` runs it.

    Reference: Ren et al., "Exploration via Hindsight Goal Generation",
    NeurIPS 2019 (Alg. 1 with the protocol of appendix C.1; B.2's curves
    from 10 runs). Each seed explores ``episodes`` (K) episodes in its own
    block of ``env``, stores them in its own buffer, feeds its own
    normalisers and runs ``updates_per_episode`` updates and a target update
    per episode; the seeds' env steps, policy forwards and updates are single
    calls for all of them. Under ``schedule="episode"`` episode ``i`` of every
    seed runs at once (one env per seed steps) and is followed by its updates.

    Warm-up: actions are uniformly random (from each seed's generator) and no
    update runs until every seed's buffer holds ``warmup_steps`` transitions;
    with episodes of the horizon's length the seeds fill their buffers alike,
    so this is each single run's warm-up.

    Before its first reset a cycle copies the stacked networks into each
    seed's own modules (:meth:`StackedDDPG.export
    <torchrl_hgg.stacking.StackedDDPG.export>`), so an HGG proposer matches
    with its seed's current critic.

    Args:
        env (EnvBase): the S seeds' envs, seed-major: a batch of ``S * K``
            envs with ``"episode"``, ``S * R`` with ``"cycle"`` (R divides K).
        stack (StackedDDPG): the seeds' agents.
        buffers (sequence of TrajectoryReplayBuffer): one per seed.
        exploration (StackedHERExploration): the seeds' exploration, with
            their random streams.

    Keyword Args:
        episodes (int, optional): K, episodes per seed and cycle. Defaults to ``50``.
        horizon (int, optional): steps per episode. Defaults to ``50``.
        updates_per_episode (int, optional): Defaults to ``20``.
        warmup_steps (int, optional): Defaults to ``10_000``.
        schedule (Schedule or str, optional): Defaults to ``"cycle"``.
        normalizer_data (NormalizerData or str, optional): Defaults to ``"sampled"``.
        normalize_next_observation (bool, optional): Defaults to ``False``.
        observation_key (NestedKey, optional): Defaults to ``"observation"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        action_key (NestedKey, optional): Defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from torchrl_hgg import HERDDPGLoss, make_actor_critic
        >>> from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
        >>> from torchrl_hgg.stacking import StackedDDPG, StackedHERExploration
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> S, K = 2, 3
        >>> stack = StackedDDPG([HERDDPGLoss(*make_actor_critic(2, 2, 2, hidden_sizes=(16,))[:2])
        ...                      for _ in range(S)])
        >>> buffers = [TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), capacity=50,
        ...                                   batch_size=16) for _ in range(S)]
        >>> explore = StackedHERExploration(stack, [torch.Generator().manual_seed(s) for s in range(S)])
        >>> cycle = StackedTrainingCycle(make_point_env(num_envs=S * K, seed=0), stack, buffers,
        ...     explore, episodes=K, horizon=20, updates_per_episode=2, warmup_steps=40,
        ...     schedule="episode")
        >>> result = cycle.run()
        >>> result["episodes"].batch_size, [len(b) for b in buffers], result["loss_value"].shape
        (torch.Size([2, 3, 20]), [3, 3], torch.Size([2]))
    """

    def __init__(
        self,
        env: EnvBase,
        stack: StackedDDPG,
        buffers: Sequence[TrajectoryReplayBuffer],
        exploration: StackedHERExploration,
        *,
        episodes: int = 50,
        horizon: int = 50,
        updates_per_episode: int = 20,
        warmup_steps: int = 10_000,
        schedule: Schedule | str = Schedule.CYCLE,
        normalizer_data: NormalizerData | str = NormalizerData.SAMPLED,
        normalize_next_observation: bool = False,
        observation_key: NestedKey = "observation",
        desired_goal_key: NestedKey = "desired_goal",
        action_key: NestedKey = "action",
    ):
        set_cycle_settings(
            self, episodes=episodes, horizon=horizon, updates_per_episode=updates_per_episode,
            warmup_steps=warmup_steps, schedule=schedule, normalizer_data=normalizer_data,
            normalize_next_observation=normalize_next_observation,
        )  # fmt: skip
        if not isinstance(stack, StackedDDPG):
            raise ValueError(f"stack must be a StackedDDPG, got {type(stack).__name__}.")
        seeds = stack.seeds
        buffers = list(buffers)
        if len(buffers) != seeds or len({id(b) for b in buffers}) != seeds:
            raise ValueError(
                f"each of the {seeds} seeds needs a replay buffer of its own, got "
                f"{len(buffers)} buffers ({len({id(b) for b in buffers})} distinct)."
            )
        if (
            not isinstance(exploration, StackedHERExploration)
            or len(exploration.generators) != seeds
        ):
            raise ValueError(
                f"exploration must be a StackedHERExploration of the stack's {seeds} seeds, "
                f"got {exploration!r}."
            )
        batch = env.batch_size.numel() if env.batch_size else 1
        if batch % seeds:
            raise ValueError(
                f"the env's batch ({batch} envs) must hold every one of the {seeds} seeds' "
                "envs, seed-major: S x (envs per seed)."
            )
        per_seed = batch // seeds
        if self.schedule is Schedule.EPISODE:
            if per_seed != self.episodes:
                raise ValueError(
                    f"schedule='episode' resets all K={self.episodes} envs of each of the "
                    f"{seeds} seeds together: env must have batch size [{seeds * self.episodes}], "
                    f"got {list(env.batch_size)}."
                )
            if not supports_partial_steps(env):
                raise ValueError(
                    "schedule='episode' needs an env that honours TorchRL's partial steps (a "
                    "'_step' mask): a batched make_goal_env, a SerialEnv or a ParallelEnv."
                )
        elif self.episodes % per_seed:
            raise ValueError(
                f"each seed's {per_seed} envs of the batch must divide episodes={self.episodes}."
            )
        check_terminal_observations(env)
        check_goal_proposals(env)
        check_goal_env(
            env,
            horizon=self.horizon,
            partial_steps=self.schedule is Schedule.EPISODE,
            needs_success=False,
            observation_key=observation_key,
            achieved_goal_key=getattr(buffers[0].sampler, "achieved_goal_key", "achieved_goal"),
            desired_goal_key=desired_goal_key,
        )
        self.env = env
        self.stack = stack
        self.buffers = buffers
        self.exploration = exploration
        self.policy = TensorDictSequential(
            stack.actor_module(
                observation_key=observation_key,
                desired_goal_key=desired_goal_key,
                action_key=action_key,
            ),
            exploration,
        )
        self._warmup_policy = _UniformActions(exploration)
        self.observation_key = observation_key
        self.desired_goal_key = desired_goal_key
        self.action_key = action_key
        self.updates = 0
        self.timings: dict[str, float] = {}

    @property
    def seeds(self) -> int:
        return self.stack.seeds

    @property
    def warm(self) -> bool:
        """Whether every seed's buffer holds ``warmup_steps`` transitions."""
        return all(buffer.num_transitions >= self.warmup_steps for buffer in self.buffers)

    def run(self) -> TensorDict:
        """Runs one cycle of every seed.

        Returns:
            a TensorDict of batch ``[S]`` with ``"episodes"`` (each seed's K
            episodes, ``[S, K, horizon]``, with a ``("collector", "mask")``
            where some ended early), ``"loss_actor"`` and ``"loss_value"``
            (each seed's means over the cycle's updates, ``nan`` without
            updates) and ``"updates"`` (how many ran, per seed).
        """
        self._timer = defaultdict(float)
        self._losses = []
        self.stack.export()
        if self.schedule is Schedule.EPISODE:
            per_seed = self._run_per_episode()
        else:
            per_seed = self._run_per_batch()
        self.timings = dict(self._timer)
        if any(MASK_KEY in episodes.keys(True) for episodes in per_seed):
            for episodes in per_seed:
                if MASK_KEY not in episodes.keys(True):
                    episodes.set(MASK_KEY, torch.ones(episodes.shape, dtype=torch.bool))
        if self._losses:
            losses = torch.stack([loss.select("loss_actor", "loss_value") for loss in self._losses])
            losses = losses.apply(lambda x: x.mean(0), batch_size=[self.seeds])
        else:
            nan = torch.full((self.seeds,), float("nan"))
            losses = TensorDict(loss_actor=nan, loss_value=nan.clone(), batch_size=[self.seeds])
        losses.set("episodes", torch.stack(per_seed))
        losses.set("updates", torch.full((self.seeds,), len(self._losses)))
        return losses

    def _run_per_batch(self) -> list[TensorDictBase]:
        envs_per_seed = self.env.batch_size.numel() // self.seeds
        collected = [[] for _ in range(self.seeds)]
        for _ in range(self.episodes // envs_per_seed):
            start = time.perf_counter()
            with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
                rollout = self.env.rollout(
                    self.horizon,
                    self.policy if self.warm else self._warmup_policy,
                    break_when_any_done=False,
                    break_when_all_done=True,
                )
            rollout = first_episodes(rollout.reshape(-1, rollout.shape[-1]), self.horizon)
            self._timer["rollout"] += time.perf_counter() - start
            blocks = rollout.reshape(self.seeds, envs_per_seed, self.horizon)
            self._store(list(blocks.unbind(0)))
            if self.warm:
                for _ in range(envs_per_seed):
                    self._learn()
            for seed, block in enumerate(blocks.unbind(0)):
                collected[seed].append(block)
        return [pad_episodes(parts, self.horizon) for parts in collected]

    def _run_per_episode(self) -> list[TensorDictBase]:
        start = time.perf_counter()
        # One reset of all S x K envs: each seed's proposer matches its K targets at once.
        state = self.env.reset()
        self._timer["rollout"] += time.perf_counter() - start
        collected = [[] for _ in range(self.seeds)]
        for index in range(self.episodes):
            start = time.perf_counter()
            episodes, state = self._explore_one(state, index)
            self._timer["rollout"] += time.perf_counter() - start
            self._store(episodes)
            if self.warm:
                self._learn()
            for seed, episode in enumerate(episodes):
                collected[seed].append(episode)
        return [pad_episodes(parts, self.horizon) for parts in collected]

    def _explore_one(self, state: TensorDictBase, index: int):
        """Episode ``index`` of every seed at once: one env per seed steps, until its done or
        the horizon; the others wait at their reset state."""
        env, seeds = self.env, self.seeds
        rows = torch.arange(seeds) * self.episodes + index
        running = torch.ones(seeds, dtype=torch.bool)
        lengths = torch.full((seeds,), self.horizon)
        policy = self.policy if self.warm else self._warmup_policy
        steps = []
        with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
            for step in range(self.horizon):
                acted = policy(state[rows])
                action = state.get(self.action_key, None)
                value = acted.get(self.action_key)
                action = (
                    value.new_zeros(env.batch_size + value.shape[1:])
                    if action is None
                    else action.clone()
                )
                action[rows] = value
                state.set(self.action_key, action)
                stepping = torch.zeros(env.batch_size, dtype=torch.bool)
                stepping[rows[running]] = True
                state.set("_step", stepping)
                state = env.step(state)
                state.pop("_step", None)
                # Views are enough: every step writes new tensors, and stack copies.
                steps.append(state[rows])
                done = state.get(("next", "done"))[rows].reshape(seeds, -1).any(-1)
                ended = done.cpu() & running
                lengths[ended] = step + 1
                running &= ~ended
                state = env.step_mdp(state)
                if not running.any():
                    break
        episodes = torch.stack(steps, 1)
        if episodes.shape[1] == self.horizon:
            # An episode that ran the whole horizon ends there, whatever the env's time limit.
            full = lengths == self.horizon
            if bool(full.all()):
                return list(end_at_horizon(episodes).unbind(0)), state
            end_at_horizon(episodes, rows=full)
        valid = torch.arange(episodes.shape[1]) < lengths.unsqueeze(-1)
        episodes.set(MASK_KEY, valid)
        padded = pad_episodes(episodes, self.horizon)
        return [
            episode if int(length) < self.horizon else _without(episode, MASK_KEY)
            for episode, length in zip(padded.unbind(0), lengths, strict=True)
        ], state

    def _store(self, episodes: list[TensorDictBase]) -> None:
        """Each seed's new episodes (``[E, horizon]`` or ``[horizon]``) into its own buffer."""
        start = time.perf_counter()
        for buffer, episode in zip(self.buffers, episodes, strict=True):
            buffer.extend(episode if episode.batch_dims == 2 else episode.unsqueeze(0))
        self._timer["store"] += time.perf_counter() - start
        start = time.perf_counter()
        count = episodes[0].shape[0] if episodes[0].batch_dims == 2 else 1
        if self.normalizer_data is NormalizerData.ROLLOUT:
            for seed, (buffer, episode) in enumerate(zip(self.buffers, episodes, strict=True)):
                relabelled = buffer.sampler.relabel(
                    episode if episode.batch_dims == 2 else episode.unsqueeze(0)
                )
                self._update_normalizers(relabelled, seed=seed)
        else:
            for _ in range(count):
                self._update_normalizers(_stack_seeds([b.sample() for b in self.buffers]))
        self._timer["normalizers"] += time.perf_counter() - start

    def _update_normalizers(self, transitions: TensorDictBase, seed: int | None = None) -> None:
        """``transitions``: ``[S, B]`` for every seed, or one seed's ``[B]``."""
        observation = transitions.get(self.observation_key)
        goal = transitions.get(self.desired_goal_key)
        if self.normalize_next_observation:
            next_observation = transitions.get(("next", self.observation_key))
            observation = torch.cat([observation, next_observation], -2)
            goal = torch.cat([goal, goal], -2)
        if seed is None:
            self.stack.obs_normalizer.update(observation)
            self.stack.goal_normalizer.update(goal)
        else:
            self.stack.obs_normalizer.update_seed(seed, observation)
            self.stack.goal_normalizer.update_seed(seed, goal)

    def _learn(self) -> None:
        """One episode's worth of learning for every seed: its updates, then the target update."""
        start = time.perf_counter()
        batches = _stack_seeds([b.sample_many(self.updates_per_episode) for b in self.buffers])
        self._timer["sample"] += time.perf_counter() - start
        for batch in batches.unbind(1):
            start = time.perf_counter()
            self._losses.append(self.stack.update(batch))
            self._timer["updates"] += time.perf_counter() - start
        start = time.perf_counter()
        self.stack.update_target()
        self._timer["updates"] += time.perf_counter() - start
        self.updates += self.updates_per_episode
