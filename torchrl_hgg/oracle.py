"""The success-rate oracle of HGG's curriculum comparison (appendix B.4)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import torch
from tensordict import NestedKey
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_hgg._validation import Choice, check_positive_int


class OracleEstimator(Choice):
    """How :class:`SuccessRateOracle` estimates ``f(pi, g)`` (Ren et al., 2019, appendix B.4).

    ``"exact"``: appendix B.4 as written, ``samples`` fresh goals in the ball
    of every queried goal, one rollout each. ``"shared"``: one set of
    ``shared_rollouts`` goals drawn uniformly from a box covering every
    queried ball, each rolled out once, and for each queried goal the
    success fraction of those that fall into its ball: each estimate is still
    a mean over goals uniform in its ball (so unbiased), from fewer env steps
    when balls overlap, as those of a curriculum's candidates do. How many
    rollouts a ball caught is in :attr:`SuccessRateOracle.ball_counts`: it
    falls with the box's volume, so a 3-D goal region leaves fewer per ball
    than a table's 2-D one for the same ``shared_rollouts``.

    Examples:
        >>> OracleEstimator("shared") is OracleEstimator.SHARED
        True
    """

    EXACT = "exact"
    SHARED = "shared"


class SuccessRateOracle:
    """``f(pi, g)``: how often the deterministic policy succeeds on goals near ``g`` (HGG, appendix B.4).

    Ren et al., 2019, appendix B.4: on an env that is deterministic from a
    fixed initial state, ``f(pi, g)`` is the fraction of goals ``g'`` of the
    ball ``B(g, delta_g)`` (``delta_g`` the success threshold) on which the
    deterministic policy succeeds, estimated from ``10^2`` samples. Every
    rollout starts from a reset of ``env`` and explores toward its ``g'``
    (written over the env's goal before each policy call); all rollouts of a
    query run batched, one policy call per step for the whole batch.
    :attr:`env_steps` counts what the oracle spent (padding of the last batch
    included), apart from any training, :attr:`seconds` the wall-clock
    time of its rollouts, and :attr:`ball_counts` how many rollouts each
    estimate of the last query rests on.

    The ball spans the goal coordinates ``ball_dims`` (the others are kept):
    the coordinates along which the task's goals vary, e.g. x and y of a
    table-top push whose goals all lie on the table. The shared estimator
    rolls out toward the first queried goal's other coordinates, so its
    queried goals must agree on them.

    Args:
        actor (TensorDictModuleBase): the policy, run deterministically.
        env (EnvBase): a batched env of the task, batch size ``[n]``, reset
            to the fixed initial state; rollouts run ``n`` at a time.
        reward_fn (callable): ``reward_fn(achieved_goal, desired_goal)``;
            success is ``reward == 0`` at the last step, as in testing.

    Keyword Args:
        radius (float): ``delta_g``, the ball's radius.
        horizon (int): steps per rollout (the task's episode length).
        samples (int, optional): goals per ball of the exact estimator.
            Defaults to ``100`` (appendix B.4).
        estimator (OracleEstimator or str, optional): ``"exact"`` or
            ``"shared"``. Defaults to ``"exact"``.
        shared_rollouts (int, optional): rollouts per query of the shared
            estimator. Defaults to ``1000``.
        ball_dims (sequence of int, optional): the ball's coordinates;
            ``None`` means all. Defaults to ``None``.
        generator (torch.Generator, optional): source of the ball samples.
            Defaults to ``None`` (the global generator).
        observation_key, achieved_goal_key, desired_goal_key (NestedKey,
            optional): Defaults to ``"observation"``, ``"achieved_goal"``,
            ``"desired_goal"``.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> reach = TensorDictModule(lambda o, g: (10 * (g - o)).clamp(-1, 1), ["observation", "desired_goal"], ["action"])
        >>> oracle = SuccessRateOracle(reach, make_point_env(num_envs=10, seed=0), point_reward_fn(),
        ...                            radius=0.1, horizon=20, samples=10)
        >>> oracle.success_rate(torch.tensor([[0.0, 0.5], [5.0, 5.0]]))  # in the box: reached; off it: not
        tensor([1., 0.])
        >>> oracle.env_steps  # 2 goals x 10 samples x 20 steps
        400
        >>> oracle.ball_counts  # rollouts behind each estimate
        tensor([10, 10])
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        env: EnvBase,
        reward_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        *,
        radius: float,
        horizon: int,
        samples: int = 100,
        estimator: OracleEstimator | str = OracleEstimator.EXACT,
        shared_rollouts: int = 1000,
        ball_dims: Sequence[int] | None = None,
        generator: torch.Generator | None = None,
        observation_key: NestedKey = "observation",
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
    ):
        if not radius > 0:
            raise ValueError(f"radius must be > 0, got {radius!r}.")
        if len(env.batch_size) != 1:
            raise ValueError(
                f"env must be batched with one batch dimension, got batch size {env.batch_size}."
            )
        if not callable(reward_fn):
            raise ValueError(f"reward_fn must be callable, got {reward_fn!r}.")
        self.actor = actor
        self.env = env
        self.reward_fn = reward_fn
        self.radius = float(radius)
        self.horizon = check_positive_int("horizon", horizon)
        self.samples = check_positive_int("samples", samples)
        self.estimator = OracleEstimator.parse(estimator, "estimator")
        self.shared_rollouts = check_positive_int("shared_rollouts", shared_rollouts)
        self.ball_dims = None if ball_dims is None else tuple(int(d) for d in ball_dims)
        self.generator = generator
        self.observation_key = observation_key
        self.achieved_goal_key = achieved_goal_key
        self.desired_goal_key = desired_goal_key
        self.env_steps = 0
        self.seconds = 0.0
        self.ball_counts: torch.Tensor | None = None

    def success_rate(self, goals: torch.Tensor) -> torch.Tensor:
        """``f(pi, g)`` for each of ``goals`` (``[n, goal_dim]``), a ``[n]`` tensor.

        With the shared estimator a goal whose ball caught none of the shared
        rollouts gets ``nan`` (unknown).
        """
        if goals.ndim != 2 or goals.shape[0] < 1:
            raise ValueError(f"goals must have shape [n, goal_dim], got {tuple(goals.shape)}.")
        dims = self._dims(goals.shape[-1])
        if self.estimator is OracleEstimator.EXACT:
            offsets = self._ball(goals.shape[0] * self.samples, len(dims), goals)
            trial_goals = goals.repeat_interleave(self.samples, 0)
            trial_goals[:, dims] += offsets
            success = self.rollout_success(trial_goals).to(goals.dtype)
            self.ball_counts = torch.full((goals.shape[0],), self.samples)
            return success.reshape(goals.shape[0], self.samples).mean(-1)
        others = [d for d in range(goals.shape[-1]) if d not in dims]
        if others and not (goals[:, others] == goals[:1, others]).all():
            raise ValueError(
                f"the shared estimator's goals must agree outside ball_dims {list(dims)} (on "
                f"coordinates {others}): its rollouts share those of the first goal; use "
                f"estimator='exact' or one query per value."
            )
        low = goals[:, dims].amin(0) - self.radius
        high = goals[:, dims].amax(0) + self.radius
        uniform = torch.rand(
            self.shared_rollouts, len(dims), generator=self.generator, dtype=goals.dtype
        ).to(goals.device)
        trial_goals = goals[:1].repeat(self.shared_rollouts, 1)
        trial_goals[:, dims] = low + (high - low) * uniform
        success = self.rollout_success(trial_goals).to(goals.dtype)
        inside = (
            torch.linalg.vector_norm(goals[:, None, dims] - trial_goals[None, :, dims], dim=-1)
            <= self.radius
        )
        counts = inside.sum(-1)
        self.ball_counts = counts
        rates = (inside * success).sum(-1) / counts.clamp(min=1)
        return torch.where(counts > 0, rates, torch.full_like(rates, float("nan")))

    def rollout_success(self, goals: torch.Tensor) -> torch.Tensor:
        """Roll the deterministic policy out toward each goal from a reset; ``[n]`` bool success."""
        batch = self.env.batch_size[0]
        results = []
        for start in range(0, goals.shape[0], batch):
            chunk = goals[start : start + batch]
            # The env's batch size is fixed: the last batch is padded with copies of its first
            # goal, whose steps are spent too and so counted.
            padded = torch.cat([chunk, chunk[:1].expand(batch - chunk.shape[0], -1)])
            results.append(self._run(padded)[: chunk.shape[0]])
        return torch.cat(results)

    def _run(self, goals: torch.Tensor) -> torch.Tensor:
        start = time.perf_counter()
        td = self.env.reset()
        goals = goals.to(td.device)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(self.horizon):
                td.set(self.desired_goal_key, goals)
                td = self.env.step(self.actor(td))
                td = td.get("next").clone(False)
        self.env_steps += self.horizon * goals.shape[0]
        success = self.reward_fn(td.get(self.achieved_goal_key), goals).reshape(-1) == 0
        self.seconds += time.perf_counter() - start
        return success

    def _dims(self, goal_dim: int) -> list[int]:
        dims = list(range(goal_dim)) if self.ball_dims is None else list(self.ball_dims)
        if not dims or max(dims) >= goal_dim or min(dims) < 0 or len(set(dims)) < len(dims):
            raise ValueError(
                f"ball_dims must be distinct goal coordinates in [0, {goal_dim}) (goals of "
                f"dimension {goal_dim}), at least one; got {self.ball_dims}."
            )
        return dims

    def _ball(self, n: int, dim: int, like: torch.Tensor) -> torch.Tensor:
        """``n`` points uniform in the ``dim``-ball of radius ``radius``."""
        direction = torch.randn(n, dim, generator=self.generator, dtype=like.dtype)
        direction = direction / torch.linalg.vector_norm(direction, dim=-1, keepdim=True)
        length = torch.rand(n, 1, generator=self.generator, dtype=like.dtype) ** (1.0 / dim)
        return (self.radius * length * direction).to(like.device)

    def state_dict(self) -> dict:
        """The env steps and seconds spent and the ball sampler's state (not the env's streams)."""
        return {
            "env_steps": self.env_steps,
            "seconds": self.seconds,
            "generator": None if self.generator is None else self.generator.get_state(),
        }

    def load_state_dict(self, state_dict: dict) -> None:
        self.env_steps = int(state_dict["env_steps"])
        self.seconds = float(state_dict.get("seconds", 0.0))  # states saved before it existed
        if (state_dict["generator"] is None) != (self.generator is None):
            # Resuming would silently draw other balls than the saved run did.
            raise ValueError(
                "the saved oracle and this one must both have a generator or neither: saved "
                f"{'with' if state_dict['generator'] is not None else 'without'}, this one "
                f"{'with' if self.generator is not None else 'without'}."
            )
        if self.generator is not None:
            self.generator.set_state(state_dict["generator"])
