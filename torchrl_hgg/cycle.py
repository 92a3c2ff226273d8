"""The training cycle of HGG and HER: explore K episodes, store them, learn.

One cycle of Ren et al. (NeurIPS 2019, Alg. 1, with the protocol of appendix
C.1): K envs reset on the target distribution (a goal-proposal transform such
as :class:`~torchrl_hgg.transforms.HGGTransform` swaps in its exploration
goals on that reset), the K episodes go into the replay buffer, the
observation and goal normalisers are fed, each episode is followed by
``updates_per_episode`` minibatch updates and one target update (the
transform offers each finished episode to the HGG pool). Until the buffer holds
``warmup_steps`` transitions the actions are uniformly random and no update
runs.
"""

from __future__ import annotations

import time
from collections import defaultdict

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_hgg._validation import Choice, check_positive_int
from torchrl_hgg.env_contract import check_goal_env
from torchrl_hgg.envs.make import _innermost, check_terminal_observations, supports_partial_steps
from torchrl_hgg.episodes import MASK_KEY, pad_episodes
from torchrl_hgg.replay import TrajectoryReplayBuffer
from torchrl_hgg.transforms import check_goal_proposals


class Schedule(Choice):
    """When a cycle trains, relative to its K exploration episodes.

    ``"cycle"``: the K episodes are rolled out together (in batches of
    ``rollout_batch`` envs, each batch reset together) with the policy of the
    batch's start; the updates of a batch's episodes follow the batch.

    ``"episode"`` (the HGG authors' code): the K envs are reset together, so
    the goal proposer matches all K targets once, then the episodes run one
    after another, each followed by its normaliser batch, its updates and the
    target update: episode ``i + 1`` is collected by the policy updated after
    episode ``i``. Needs an env that supports TorchRL's partial steps (a
    ``"_step"`` mask): :func:`~torchrl_hgg.envs.make.make_goal_env`'s batched
    envs and TorchRL's ``SerialEnv`` / ``ParallelEnv`` do.
    """

    CYCLE = "cycle"
    EPISODE = "episode"


_ENDS_AT_HORIZON = (("next", "truncated"), ("next", "done"))


def first_episodes(rollout: TensorDictBase, horizon: int) -> TensorDictBase:
    """Each row of a ``break_when_all_done`` rollout (``[envs, steps]``) up to its first done,
    padded to ``horizon`` with a ``("collector", "mask")``; rows of ``horizon`` steps as they are."""
    if rollout.shape[1] == horizon:
        # An episode ends at the horizon, whatever the env's limit (as set_truncated).
        end_at_horizon(rollout)
    ends = rollout.get(("next", "done")).reshape(*rollout.shape, -1).any(-1)
    # Steps after a row's first done repeat its last one (the env waited).
    valid = (ends.cumsum(1) - ends.long()) == 0
    if rollout.shape[1] == horizon and bool(valid.all()):
        return rollout
    rollout.set(MASK_KEY, valid)
    return pad_episodes(rollout, horizon)


def end_at_horizon(episode: TensorDictBase, rows: torch.Tensor | None = None) -> TensorDictBase:
    """Marks the last step of episodes (``[E, T]``, or only ``rows`` of them) truncated and done."""
    for key in _ENDS_AT_HORIZON:
        flags = episode.get(key, None)
        if flags is not None:
            flags[slice(None) if rows is None else rows, -1] = True
    return episode


class NormalizerData(Choice):
    """What feeds the observation and goal normalisers.

    ``"sampled"`` (the HGG authors' code): one minibatch per new episode,
    drawn like a training batch (relabelling and prioritisation included).
    ``"rollout"`` (the HER baselines): every new transition once, its goal
    relabelled as in training. With energy prioritisation the training data
    are mostly the rare episodes where the object moved; rollout statistics
    then clip them (FetchPush-interval HGG+EBP: 0.06 vs 0.84 test success at
    2,000 episodes, ``results/README.md``).
    """

    SAMPLED = "sampled"
    ROLLOUT = "rollout"


def set_cycle_settings(
    cycle, *, episodes, horizon, updates_per_episode, warmup_steps, schedule, normalizer_data,
    normalize_next_observation,
) -> None:  # fmt: skip
    """Checks a training cycle's settings and sets them on ``cycle`` (single or stacked)."""
    cycle.schedule = Schedule.parse(schedule, "schedule")
    cycle.normalizer_data = NormalizerData.parse(normalizer_data, "normalizer_data")
    cycle.episodes = check_positive_int("episodes", episodes)
    cycle.horizon = check_positive_int("horizon", horizon)
    cycle.updates_per_episode = check_positive_int("updates_per_episode", updates_per_episode)
    if isinstance(warmup_steps, bool) or not isinstance(warmup_steps, int) or warmup_steps < 0:
        raise ValueError(f"warmup_steps must be an integer >= 0, got {warmup_steps!r}.")
    if not isinstance(normalize_next_observation, bool):
        raise ValueError(
            f"normalize_next_observation must be a bool, got {normalize_next_observation!r}."
        )
    cycle.warmup_steps = warmup_steps
    cycle.normalize_next_observation = normalize_next_observation


class TrainingCycle:
    """One training cycle of DDPG + HER with goal proposals (HGG, Ren et al., 2019, Alg. 1).

    Each call of :meth:`run` explores ``episodes`` (K) episodes of ``horizon``
    steps in ``env``, stores them in ``buffer``, feeds the normalisers, runs
    ``updates_per_episode`` minibatch updates and one target update per
    episode with ``optimizer_step``. The goals the episodes explore toward are
    the env's own (HER), or whatever a goal-proposal transform of ``env`` puts
    there on reset (HGG): the cycle calls no proposer, and the transform
    itself feeds its pool with every episode that ends.

    Episodes that end early (an env that terminates on success): each env
    runs one episode per cycle and stops at its first done, under both
    schedules. With ``"episode"`` env ``i`` steps until its done; with
    ``"cycle"`` the batch is rolled out with TorchRL's
    ``break_when_all_done=True``, so an env that is done waits out the
    others (partial steps, never reset inside the rollout) and the rollout
    ends when all are done or at ``horizon``. Either way no stored row holds
    two episodes: the episodes are stored padded to ``[K, horizon]`` with a
    boolean ``("collector", "mask")`` of their valid steps (see
    :class:`~torchrl_hgg.replay.TrajectoryReplayBuffer`), and an env whose
    episodes end early needs partial steps under ``"cycle"`` too. Episodes
    of ``horizon`` steps are rolled out, stored and returned as they always
    were, without a mask.

    Phase timings of the last cycle are in :attr:`timings` (seconds):
    ``rollout`` (including the proposals made on reset), ``store``,
    ``normalizers``, ``sample`` and ``updates`` (minibatch and target updates).

    Args:
        env (EnvBase): batched goal-conditioned env; its batch size is the
            number of episodes rolled out together (K with ``"episode"``, the
            rollout batch with ``"cycle"``). Refused where
            :func:`~torchrl_hgg.transforms.check_goal_proposals` finds a
            goal-proposal transform appended over it but not part of it (the
            return value of ``env.append_transform`` dropped), or inside its
            sub-envs.
        policy (TensorDictModuleBase): the exploration policy (actor and
            exploration noise), called under ``ExplorationType.RANDOM``. With
            ``"episode"`` it is called on the stepping env's entry alone and
            its ``out_keys`` are written back into the batch.
        buffer (TrajectoryReplayBuffer): the replay buffer; its sampler
            relabels minibatches (and, for ``"rollout"``, the new episodes).
        optimizer_step: the agent's optimisation step, e.g.
            :class:`~torchrl_hgg.optimizer_step.DDPGOptimizerStep`: ``update(batch)``,
            ``update_target()`` and ``update_normalizers(transitions)``.

    Keyword Args:
        episodes (int, optional): K, the episodes per cycle. Defaults to ``50``.
        horizon (int, optional): steps per episode, the most where episodes
            end early. Defaults to ``50``.
        updates_per_episode (int, optional): minibatch updates after each
            episode. Defaults to ``20``.
        warmup_steps (int, optional): transitions in the buffer (valid steps)
            before the first update; until then actions are uniformly random.
            Defaults to ``10_000``.
        schedule (Schedule or str, optional): ``"cycle"`` or ``"episode"``.
            Defaults to ``"cycle"``.
        normalizer_data (NormalizerData or str, optional): ``"sampled"`` or
            ``"rollout"``. Defaults to ``"sampled"``.
        normalize_next_observation (bool, optional): feed the observation
            normaliser ``o_{t+1}`` beside ``o_t`` (the authors' code
            concatenates both; their goal, fed twice, gives the same statistics
            as once). Defaults to ``False`` (``o_t`` only, the HER baselines).
        observation_key (NestedKey, optional): Defaults to ``"observation"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        action_key (NestedKey, optional): Defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictSequential
        >>> from torchrl_hgg import DDPGOptimizerStep, HERDDPGLoss, HERExploration, make_actor_critic
        >>> from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> env = make_point_env(num_envs=4, seed=0)
        >>> actor, critic, obs_norm, goal_norm = make_actor_critic(2, 2, 2, hidden_sizes=(32,))
        >>> step = DDPGOptimizerStep(HERDDPGLoss(actor, critic), obs_normalizer=obs_norm,
        ...                          goal_normalizer=goal_norm)
        >>> buffer = TrajectoryReplayBuffer(sampler=HERSampler(point_reward_fn()), capacity=100,
        ...                                 batch_size=32)
        >>> policy = TensorDictSequential(actor, HERExploration(actor))
        >>> cycle = TrainingCycle(env, policy, buffer, step,
        ...                       episodes=4, horizon=20, updates_per_episode=2, warmup_steps=40,
        ...                       schedule="episode")
        >>> result = cycle.run()
        >>> result["episodes"].batch_size, len(buffer), cycle.updates
        (torch.Size([4, 20]), 4, 6)
    """

    def __init__(
        self,
        env: EnvBase,
        policy: TensorDictModuleBase,
        buffer: TrajectoryReplayBuffer,
        optimizer_step,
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
        for name in ("update", "update_target", "update_normalizers"):
            if not callable(getattr(optimizer_step, name, None)):
                raise ValueError(
                    f"optimizer_step must have an {name}() method, got {type(optimizer_step).__name__}."
                )
        check_terminal_observations(env)
        check_goal_proposals(env)
        batch = env.batch_size.numel() if env.batch_size else 1
        if self.schedule is Schedule.EPISODE and not env.batch_size:
            raise ValueError(
                "schedule='episode' steps one env of a batch at a time: give it a batched env "
                "of K envs (with K=1 it is the same as schedule='cycle', use that)."
            )
        if self.schedule is Schedule.EPISODE and not supports_partial_steps(env):
            raise ValueError(
                "schedule='episode' needs an env that honours TorchRL's partial steps (a "
                "'_step' mask): a batched torchrl_hgg.make_env / make_goal_env, a SerialEnv or "
                f"a ParallelEnv; got {type(env).__name__} over {type(_innermost(env)).__name__}."
            )
        if self.schedule is Schedule.EPISODE and batch != self.episodes:
            raise ValueError(
                f"schedule='episode' resets all K={self.episodes} envs together: env must have "
                f"batch size [{self.episodes}], got {list(env.batch_size)}."
            )
        if self.episodes % batch:
            raise ValueError(
                f"the env's batch ({batch} envs) must divide episodes={self.episodes}."
            )
        # Whatever the specific checks above let through (dtypes, keys, the time limit).
        check_goal_env(
            env,
            horizon=self.horizon,
            partial_steps=self.schedule is Schedule.EPISODE,
            needs_success=False,
            observation_key=observation_key,
            # The cycle reads no achieved goal; its buffer's sampler names the env's.
            achieved_goal_key=getattr(buffer.sampler, "achieved_goal_key", "achieved_goal"),
            desired_goal_key=desired_goal_key,
        )
        self.env = env
        self.policy = policy
        self.buffer = buffer
        self.optimizer_step = optimizer_step
        self.observation_key = observation_key
        self.desired_goal_key = desired_goal_key
        self.action_key = action_key
        self._policy_out_keys = list(getattr(policy, "out_keys", None) or [action_key])
        self.updates = 0
        self.timings: dict[str, float] = {}

    @property
    def warm(self) -> bool:
        """Whether the buffer holds ``warmup_steps`` transitions (updates and policy actions)."""
        return self.buffer.num_transitions >= self.warmup_steps

    def run(self) -> TensorDict:
        """Runs one cycle.

        Returns:
            a TensorDict with ``"episodes"`` (the K explored episodes, batch
            ``[K, horizon]``, in env order; with a ``("collector", "mask")``
            of their valid steps where some ended early), ``"loss_actor"`` and
            ``"loss_value"`` (means over the cycle's updates, ``nan`` without
            updates) and ``"updates"`` (how many ran).
        """
        self._timer = defaultdict(float)
        self._losses = []
        if self.schedule is Schedule.EPISODE:
            episodes = self._run_per_episode()
        else:
            episodes = self._run_per_batch()
        self.timings = dict(self._timer)
        if self._losses:
            losses = torch.stack([loss.select("loss_actor", "loss_value") for loss in self._losses])
            losses = losses.mean()
        else:
            nan = torch.tensor(float("nan"))
            losses = TensorDict(loss_actor=nan, loss_value=nan)
        losses.batch_size = []
        losses.set("episodes", episodes)
        losses.set("updates", torch.tensor(len(self._losses)))
        return losses

    def _run_per_batch(self) -> TensorDictBase:
        batches = []
        for _ in range(self.episodes // max(self.env.batch_size.numel(), 1)):
            start = time.perf_counter()
            with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
                # An env that is done waits for the others: one episode per env and row.
                rollout = self.env.rollout(
                    self.horizon,
                    self.policy if self.warm else None,
                    break_when_any_done=False,
                    break_when_all_done=True,
                )
            rollout = first_episodes(rollout.reshape(-1, rollout.shape[-1]), self.horizon)
            self._timer["rollout"] += time.perf_counter() - start
            self._store(rollout)
            if self.warm:
                for _ in range(rollout.shape[0]):
                    self._learn()
            batches.append(rollout)
        return pad_episodes(batches, self.horizon)

    def _run_per_episode(self) -> TensorDictBase:
        start = time.perf_counter()
        # One reset of all K: a goal-proposal transform matches the K targets at once.
        state = self.env.reset()
        self._timer["rollout"] += time.perf_counter() - start
        episodes = []
        for index in range(self.episodes):
            start = time.perf_counter()
            episode, state = self._explore_one(state, index)
            self._timer["rollout"] += time.perf_counter() - start
            self._store(episode)
            if self.warm:
                self._learn()
            episodes.append(episode)
        return pad_episodes(episodes, self.horizon)

    def _explore_one(self, state: TensorDictBase, index: int):
        """Steps env ``index`` alone for one episode, up to its done or the horizon; the
        others wait at their reset state."""
        env = self.env
        stepping = torch.zeros(env.batch_size, dtype=torch.bool)
        stepping[index] = True
        policy = self.policy if self.warm else None
        # Uniformly random warm-up actions, drawn for the stepping env alone.
        random_action = env.full_action_spec[self.action_key][index]
        steps = []
        with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
            for _ in range(self.horizon):
                # Only env ``index`` steps: its action alone is drawn or computed.
                if policy is None:
                    outputs = {self.action_key: random_action.rand()}
                else:
                    acted = policy(state[index])
                    outputs = {key: acted.get(key) for key in self._policy_out_keys}
                for key, value in outputs.items():
                    full = state.get(key, None)
                    full = (
                        value.new_zeros(env.batch_size + value.shape)
                        if full is None
                        else full.clone()
                    )
                    full[index] = value
                    state.set(key, full)
                state.set("_step", stepping)
                state = env.step(state)
                state.pop("_step", None)
                # Views are enough: every step writes new tensors, and stack copies.
                steps.append(state[index])
                ended = bool(state.get(("next", "done"))[index].any())
                state = env.step_mdp(state)
                if ended:
                    break
        episode = torch.stack(steps).unsqueeze(0)
        if len(steps) < self.horizon:
            return pad_episodes(episode, self.horizon), state
        # An episode ends at the horizon, whatever the env's time limit (as set_truncated).
        return end_at_horizon(episode), state

    def _store(self, episodes: TensorDictBase) -> None:
        start = time.perf_counter()
        self.buffer.extend(episodes)
        self._timer["store"] += time.perf_counter() - start
        start = time.perf_counter()
        if self.normalizer_data is NormalizerData.ROLLOUT:
            self._update_normalizers(self.buffer.sampler.relabel(episodes))
        else:
            for _ in range(episodes.shape[0]):
                self._update_normalizers(self.buffer.sample())
        self._timer["normalizers"] += time.perf_counter() - start

    def _update_normalizers(self, transitions: TensorDictBase) -> None:
        if self.normalize_next_observation:
            observation = transitions.get(self.observation_key)
            next_observation = transitions.get(("next", self.observation_key))
            goal = transitions.get(self.desired_goal_key)
            transitions = TensorDict(batch_size=[2 * observation.shape[0]])
            transitions.set(self.observation_key, torch.cat([observation, next_observation]))
            transitions.set(self.desired_goal_key, torch.cat([goal, goal]))
        self.optimizer_step.update_normalizers(transitions)

    def _learn(self) -> None:
        """One episode's worth of learning: the minibatch updates, then the target update."""
        start = time.perf_counter()
        # The updates draw no random numbers, so the episode's minibatches can be
        # read at once: the same batches as one sample() before each update.
        batches = self.buffer.sample_many(self.updates_per_episode)
        self._timer["sample"] += time.perf_counter() - start
        for batch in batches.unbind(0):
            start = time.perf_counter()
            self._losses.append(self.optimizer_step.update(batch))
            self._timer["updates"] += time.perf_counter() - start
        start = time.perf_counter()
        self.optimizer_step.update_target()
        self._timer["updates"] += time.perf_counter() - start
        self.updates += self.updates_per_episode
