"""What a goal-conditioned env must provide for HGG and HER, checked in one call.

The contract (``docs/env_contract.md`` states it in full) is about keys,
shapes, dtypes, the reward function, episode ends and, for
``schedule="episode"``, partial steps. :func:`check_goal_env` reads the env's
specs and its stack (transforms, the sub-envs of a batched env), never steps
or resets it (a check must not move a run's random streams), and reports
every unmet requirement at once, each with its fix; what it finds out about
the env comes back as :class:`GoalEnvFacts`, from which the recipe derives a
task's horizon, goal size and reward range.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import NestedKey, unravel_key
from torchrl.data import Bounded
from torchrl.envs import DoubleToFloat, EnvBase, StepCounter
from torchrl.envs.batched_envs import BatchedEnvBase

from torchrl_hgg.envs.make import find_in_env_stack
from torchrl_hgg.rewards import RewardRange, reward_range_of


class GoalEnvError(ValueError):
    """An env that breaks the goal-env contract; :attr:`problems` lists each unmet requirement."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        listed = "\n".join(f"  {i}. {problem}" for i, problem in enumerate(self.problems, 1))
        super().__init__(
            f"this env does not meet the goal-env contract (docs/env_contract.md), "
            f"{len(self.problems)} problem(s):\n{listed}"
        )


@dataclass(frozen=True)
class GoalEnvFacts:
    """What :func:`check_goal_env` read off an env.

    ``time_limit`` is ``None`` where no part of the stack states one (a
    gymnasium ``max_episode_steps``, a ``StepCounter(max_steps)``);
    ``reward_range`` is ``None`` without a ``reward_fn``.
    """

    batch_size: torch.Size
    observation_dim: int
    goal_dim: int
    action_dim: int
    time_limit: int | None
    reward_range: RewardRange | None
    has_success_key: bool


def env_time_limit(env: EnvBase) -> int | None:
    """The episode length the env itself enforces, or ``None`` where none is stated.

    The smallest of a ``StepCounter``'s ``max_steps`` and a wrapped gymnasium
    env's ``max_episode_steps`` anywhere in the stack.

    Examples:
        >>> from torchrl_hgg.testing import make_point_env
        >>> env_time_limit(make_point_env(num_envs=2))
        20
    """
    limits = []
    for _, part in find_in_env_stack(env, (EnvBase, StepCounter)):
        if isinstance(part, StepCounter) and part.max_steps is not None:
            limits.append(int(part.max_steps))
        gym_env = part.__dict__.get("_env")
        if gym_env is not None and not isinstance(part, BatchedEnvBase):
            for single in getattr(gym_env, "envs", [gym_env]):
                spec = getattr(single, "spec", None)
                if getattr(spec, "max_episode_steps", None):
                    limits.append(int(spec.max_episode_steps))
    return min(limits) if limits else None


def _leaf_spec(spec, key):
    try:
        return spec[key]
    except KeyError:
        return None


def _name(key: NestedKey) -> str:
    key = unravel_key(key)
    return key if isinstance(key, str) else "/".join(key)


def check_goal_env(
    env: EnvBase,
    reward_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    *,
    horizon: int | None = None,
    partial_steps: bool = False,
    needs_success: bool = True,
    success_fn: Callable | None = None,
    goal: torch.Tensor | None = None,
    observation_key: NestedKey = "observation",
    achieved_goal_key: NestedKey = "achieved_goal",
    desired_goal_key: NestedKey = "desired_goal",
    success_key: NestedKey = "is_success",
) -> GoalEnvFacts:
    """Checks that ``env`` meets the goal-env contract; raises a :class:`GoalEnvError` listing every gap.

    In the spirit of TorchRL's :func:`~torchrl.envs.utils.check_env_specs`, for
    what HGG and HER need beyond consistent specs (``docs/env_contract.md``):

    - observation, achieved-goal and desired-goal entries (any names, passed
      here), float32, of shape ``[*batch, d]`` with the same goal size ``d``;
    - a bounded float32 action of shape ``[*batch, a]`` (DDPG scales a tanh);
    - a reward of shape ``[*batch, 1]`` and ``reward_fn(achieved_goal,
      desired_goal)`` that recomputes it on any leading shape as a sparse goal
      reward (two values: at the goal and away from it; their range sets the
      return clips);
    - a success signal: ``success_key`` among the observations, or a
      ``success_fn``;
    - episodes of the ``horizon`` the training uses: the env's own time limit
      must equal it (a shorter limit ends episodes the pool and buffer expect
      whole; a longer one never ends an episode, so HGG's pool stays empty);
    - the real last observation of each episode (no autoresetting vector env);
    - with ``partial_steps=True`` (``schedule="episode"``), an env that honours
      TorchRL's ``"_step"`` mask.

    The env is neither reset nor stepped.

    Args:
        env (EnvBase): the (batched) env, with its transforms.
        reward_fn (callable, optional): the vectorised goal reward. Defaults
            to ``None`` (not checked; no reward range in the facts).

    Keyword Args:
        horizon (int, optional): the episode length training will use.
            Defaults to ``None`` (not checked against the time limit).
        partial_steps (bool, optional): require partial-step support.
            Defaults to ``False``.
        needs_success (bool, optional): require a success signal (training
            alone does not read one; evaluation does). Defaults to ``True``.
        success_fn (callable, optional): the user's success test, which stands
            in for a ``success_key`` entry. Defaults to ``None``.
        goal (torch.Tensor, optional): goals of the env, ``[..., goal_dim]``,
            to probe ``reward_fn`` with (a zero quaternion, say, is no
            orientation). Defaults to ``None``: zeros.
        observation_key (NestedKey, optional): Defaults to ``"observation"``.
        achieved_goal_key (NestedKey, optional): Defaults to ``"achieved_goal"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        success_key (NestedKey, optional): Defaults to ``"is_success"``.

    Returns:
        the :class:`GoalEnvFacts` of the env.

    Examples:
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> facts = check_goal_env(make_point_env(num_envs=2), point_reward_fn(), horizon=20)
        >>> facts.goal_dim, facts.time_limit, facts.reward_range
        (2, 20, RewardRange(low=-1.0, high=0.0))
        >>> check_goal_env(make_point_env(num_envs=2), point_reward_fn(), horizon=10)
        Traceback (most recent call last):
        ...
        torchrl_hgg.env_contract.GoalEnvError: this env does not meet the goal-env contract (docs/env_contract.md), 1 problem(s):
          1. horizon=10 but the env ends its episodes after 20 steps: ...
    """
    from torchrl_hgg.envs.make import check_terminal_observations, supports_partial_steps

    problems = []
    batch = env.batch_size
    if len(batch) > 1:
        problems.append(
            f"batch size {list(batch)}: one batch dimension (the envs) is supported; "
            "flatten nested batches, e.g. a SerialEnv of single envs."
        )
    observations = env.observation_spec
    dims = {}
    for name, key in (
        ("observation_key", observation_key),
        ("achieved_goal_key", achieved_goal_key),
        ("desired_goal_key", desired_goal_key),
    ):
        spec = _leaf_spec(observations, key)
        if spec is None:
            problems.append(
                f"no {_name(key)!r} among the observations ({', '.join(map(_name, observations.keys(True, True)))}): "
                f"pass the env's name as {name}=..."
            )
            continue
        if spec.shape[: len(batch)] != batch or len(spec.shape) != len(batch) + 1:
            problems.append(
                f"{_name(key)!r} has shape {list(spec.shape)}; [*batch, d] = "
                f"[{', '.join(map(str, batch))}{', ' if batch else ''}d] is needed (flatten it)."
            )
            continue
        if spec.dtype != torch.float32:
            problems.append(
                f"{_name(key)!r} is {spec.dtype}; float32 is needed (the networks are float32): "
                "append torchrl.envs.DoubleToFloat() to each single env, inside any "
                "SerialEnv / ParallelEnv (outside, it breaks partial steps)."
            )
        dims[name] = spec.shape[-1]
    goal_sizes = {dims.get("achieved_goal_key"), dims.get("desired_goal_key")} - {None}
    if len(goal_sizes) > 1:
        problems.append(
            f"achieved goal of size {dims['achieved_goal_key']} and desired goal of size "
            f"{dims['desired_goal_key']}: both must be the same goal space."
        )
    action = env.action_spec
    if not isinstance(action, Bounded) or action.dtype != torch.float32:
        problems.append(
            f"the action is {type(action).__name__} of {action.dtype}; a bounded float32 "
            "action is needed (DDPG scales a tanh to its bounds)."
        )
    elif not bool(
        torch.isfinite(action.space.low).all() and torch.isfinite(action.space.high).all()
    ):
        problems.append("the action's bounds are not finite: DDPG scales a tanh to them.")
    reward_spec = env.reward_spec
    if tuple(reward_spec.shape) != (*batch, 1):
        problems.append(
            f"reward of shape {list(reward_spec.shape)}; [*batch, 1] = {[*batch, 1]} is needed."
        )
    reward_range = None
    if reward_fn is not None and len(goal_sizes) == 1:
        size = goal_sizes.pop()
        if goal is None:
            goal = observations[desired_goal_key].zero()
        goal = goal.reshape(-1, size)[:1]
        try:
            reward_range = reward_range_of(reward_fn, goal.float())
            if tuple(
                reward_fn(goal[:1, None].expand(1, 3, -1), goal[:1, None].expand(1, 3, -1)).shape
            ) != (1, 3):
                raise ValueError("it must reduce only the goal dimension")
        except Exception as error:  # every way a user's function can fail is a finding here
            problems.append(
                f"reward_fn(achieved_goal, desired_goal) is not a vectorised sparse goal reward "
                f"({type(error).__name__}: {error}); see torchrl_hgg.make_reward_fn."
            )
    has_success_key = _leaf_spec(observations, success_key) is not None
    if needs_success and not has_success_key and success_fn is None:
        problems.append(
            f"no success signal: no {_name(success_key)!r} among the observations and no "
            "success_fn. Read the env's info into it (make_goal_env(..., "
            "success_info_key=...) or a GymWrapper info-dict reader), pass "
            "success_key=..., or pass success_fn=torchrl_hgg.rewards.SuccessFromReward(reward_fn)."
        )
    # First: it starts a SerialEnv, whose sub-envs state the time limit.
    try:
        check_terminal_observations(env)
    except ValueError as error:
        problems.append(str(error))
    time_limit = env_time_limit(env)
    if horizon is not None and time_limit is not None and time_limit != horizon:
        problems.append(
            f"horizon={horizon} but the env ends its episodes after {time_limit} steps: "
            "episodes must be whole (a shorter horizon never lets an episode end, so the HGG "
            "pool stays empty; a longer one runs into the reset). Use horizon="
            f"{time_limit}, or change the env's limit (gymnasium max_episode_steps=..., "
            "StepCounter(max_steps=...))."
        )
    if partial_steps and not supports_partial_steps(env):
        problems.append(
            "schedule='episode' needs an env that honours TorchRL's partial steps (a '_step' "
            "mask): a SerialEnv / ParallelEnv, or a batched make_goal_env."
        )
    if partial_steps:
        # Over TorchRL's batched envs only (make_goal_env's own wrapper steps masks itself).
        stack = [item for _, item in find_in_env_stack(env, (BatchedEnvBase, DoubleToFloat))]
        batched = [i for i, item in enumerate(stack) if isinstance(item, BatchedEnvBase)]
        if batched and any(isinstance(item, DoubleToFloat) for item in stack[: batched[0]]):
            problems.append(
                "DoubleToFloat is appended outside the batched env: a partial step writes "
                "the stepped envs' float64 values into the batch's float32 entries and "
                "fails. Append it to each single env, inside: SerialEnv(n, lambda: "
                "TransformedEnv(GymEnv(...), DoubleToFloat()))."
            )
    if problems:
        raise GoalEnvError(problems)
    return GoalEnvFacts(
        batch_size=batch,
        observation_dim=dims["observation_key"],
        goal_dim=dims["desired_goal_key"],
        action_dim=action.shape[-1],
        time_limit=time_limit,
        reward_range=reward_range,
        has_success_key=has_success_key,
    )
