"""Turn registered goal-conditioned gymnasium ids into TorchRL environments."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, DoubleToFloat, EnvBase, SerialEnv, TransformedEnv
from torchrl.envs.batched_envs import BatchedEnvBase
from torchrl.envs.libs.gym import GymWrapper, default_info_dict_reader


class _PartialSyncVectorEnv(gym.vector.SyncVectorEnv):
    """A sync vector env (autoreset disabled) that can step a subset of its envs.

    While ``stepping`` holds a boolean mask, :meth:`step` advances only the
    masked envs; the others keep their observation and done flags, with a zero
    reward. This lets a schedule run the episodes of envs reset together one
    after another, each with the policy of its own moment.
    """

    stepping: np.ndarray | None = None

    def step(self, actions):
        if self.stepping is None:
            return super().step(actions)
        infos = {}
        self._rewards[:] = 0.0
        for i in np.flatnonzero(self.stepping):
            if self._autoreset_envs[i]:
                raise RuntimeError(f"env {i} is done: reset it before stepping it again.")
            (
                self._env_obs[i],
                self._rewards[i],
                self._terminations[i],
                self._truncations[i],
                info,
            ) = self.envs[i].step(actions[i])
            infos = self._add_info(infos, info, i)
            self._autoreset_envs[i] = self._terminations[i] or self._truncations[i]
            # Only the stepped rows change: rewriting them is the concatenation of all.
            _write_row(self._observations, i, self._env_obs[i])
        return (
            copy.deepcopy(self._observations) if self.copy else self._observations,
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )


def _write_row(batched, index: int, value) -> None:
    """Writes one env's observation into row ``index`` of the batched (dict) observation."""
    if isinstance(batched, dict):
        for key, part in batched.items():
            _write_row(part, index, value[key])
    else:
        batched[index] = value


class _GoalGymWrapper(GymWrapper):
    """``GymWrapper`` that honours TorchRL's partial steps (a ``"_step"`` mask) on a batch."""

    def _step(self, tensordict):
        stepping = tensordict.get("_step", None)
        if stepping is None or not isinstance(self._env, _PartialSyncVectorEnv):
            return super()._step(tensordict)
        self._env.stepping = stepping.reshape(-1).cpu().numpy()
        try:
            return super()._step(tensordict)
        finally:
            self._env.stepping = None


def _make_gym(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, **kwargs)


def _check_registered(env_id: str) -> None:
    """Raises a ``ValueError`` naming ``env_id`` unless gymnasium can make it.

    gymnasium-robotics registers its ids (``"FetchReach-v4"``, ``"PointMaze_UMaze-v3"``)
    when imported, which loads its simulators: seconds that only an id gymnasium
    does not know yet pays, so that ``import torchrl_hgg`` stays light.
    """
    try:
        gym.spec(env_id)
        return
    except gym.error.Error:
        pass
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    try:
        gym.spec(env_id)
    except gym.error.Error as error:
        raise ValueError(
            f"Unknown env id {env_id!r}: neither registered with gymnasium nor one of "
            f"gymnasium-robotics' ({error})"
        ) from None


def make_goal_env(
    env_id: str,
    num_envs: int = 1,
    seed: int | Sequence[int] | None = None,
    device: str | torch.device = "cpu",
    success_info_key: str = "is_success",
    **gym_kwargs,
) -> EnvBase:
    """Wrap a gymnasium goal env (dict observation) as a float32 TorchRL env.

    With ``num_envs > 1`` the copies run in a ``gymnasium.vector.SyncVectorEnv``
    whose autoreset is disabled: TorchRL then resets only the envs it is asked to,
    and the terminal ``("next", ...)`` observation is the real last state (the
    default NEXT_STEP autoreset of ``GymEnv(num_envs=...)`` zero-fills it).
    Batched copies support TorchRL's partial steps: an ``env.step`` whose input
    holds a boolean ``"_step"`` mask of the batch shape advances only those
    copies (the others keep their observation, with a zero reward).

    Args:
        env_id (str): a registered gymnasium id whose observation is a dict with
            ``observation``, ``achieved_goal`` and ``desired_goal``;
            gymnasium-robotics' ids work without importing it first.
        num_envs (int, optional): number of copies; batch size ``[num_envs]``
            when larger than 1. Defaults to ``1``.
        seed (int or sequence of int, optional): seed of the first reset;
            copy ``i`` of a batch gets ``seed + i`` (gymnasium's vector envs),
            or ``seed[i]`` from a sequence of one seed per copy (as
            :func:`~torchrl_hgg.stacking.seed_blocks` gives for stacked
            seeds). Defaults to ``None``.
        device (str or torch.device, optional): device of the returned
            tensors. Defaults to ``"cpu"``.
        success_info_key (str, optional): the env's success flag in its step
            info, read into the ``"is_success"`` entry (float32). Defaults to
            ``"is_success"`` (Fetch, Hand); gymnasium-robotics' mazes call it
            ``"success"``.
        **gym_kwargs: passed to ``gymnasium.make``.

    Examples:
        >>> import torchrl_hgg
        >>> env = make_goal_env("FetchReach-v4", num_envs=2, seed=0)
        >>> td = env.reset()
        >>> td["desired_goal"].shape, td["desired_goal"].dtype
        (torch.Size([2, 3]), torch.float32)
        >>> td["action"] = env.action_spec.rand()
        >>> td["_step"] = torch.tensor([False, True])  # step the second copy only
        >>> moved = env.step(td)["next", "observation"] != td["observation"]
        >>> moved.any(-1).tolist()
        [False, True]
        >>> make_goal_env("FetchRech-v4")
        Traceback (most recent call last):
        ...
        ValueError: Unknown env id 'FetchRech-v4': neither registered with gymnasium nor one of gymnasium-robotics' (...)
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}.")
    _check_registered(env_id)
    if num_envs == 1:
        base = _make_gym(env_id, **gym_kwargs)
    else:
        base = _PartialSyncVectorEnv(
            [partial(_make_gym, env_id, **gym_kwargs) for _ in range(num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.DISABLED,
        )
    env = _GoalGymWrapper(base, device=device)
    batch_shape = () if num_envs == 1 else (num_envs,)
    success_spec = Composite(
        is_success=Unbounded(batch_shape, dtype=torch.float32), shape=batch_shape
    )
    reader = (
        default_info_dict_reader(["is_success"], spec=success_spec)
        if success_info_key == "is_success"
        else _RenamedSuccessReader(success_info_key, spec=success_spec)
    )
    env.set_info_dict_reader(reader)
    env = TransformedEnv(env, DoubleToFloat())
    if isinstance(seed, int) and not isinstance(seed, bool):
        env.set_seed(seed)
    elif seed is not None:
        seeds = list(seed)
        if len(seeds) != num_envs or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in seeds
        ):
            raise ValueError(f"seed must be an int or one int per copy ({num_envs}), got {seed!r}.")
        if num_envs == 1:
            env.set_seed(seeds[0])
        else:  # the list goes to the vector env's reset as is: copy i gets seeds[i]
            env.set_seed(seeds, static_seed=True)
    return env


class _RenamedSuccessReader(default_info_dict_reader):
    """Reads the env's success flag from another info key into ``"is_success"``."""

    def __init__(self, info_key: str, spec: Composite):
        super().__init__(["is_success"], spec=spec)
        self.info_key = info_key

    def __call__(self, info_dict, tensordict):
        if isinstance(info_dict, dict) and self.info_key in info_dict:
            info_dict = {"is_success": np.asarray(info_dict[self.info_key], dtype=np.float32)}
        return super().__call__(info_dict, tensordict)


def _innermost(env):
    while isinstance(env, TransformedEnv):
        env = env.base_env
    return env


def supports_partial_steps(env) -> bool:
    """Whether ``env`` steps only the envs of a ``"_step"`` mask (and leaves the others waiting).

    True for TorchRL's batched envs (``SerialEnv``, ``ParallelEnv``) and for the
    batched envs of :func:`make_goal_env`, under any transforms.

    Examples:
        >>> import torchrl_hgg.testing
        >>> supports_partial_steps(make_goal_env("torchrl_hgg/PointGoal-v0", num_envs=2))
        True
    """
    base = _innermost(env)
    if isinstance(base, BatchedEnvBase):
        return True
    return isinstance(base, _GoalGymWrapper) and isinstance(base._env, _PartialSyncVectorEnv)


def find_in_env_stack(env: EnvBase, kind: type | tuple[type, ...], *, start: bool = False) -> list:
    """Every env and transform of type ``kind`` in ``env``'s whole stack, with where it sits.

    The walk goes through the transforms of each ``TransformedEnv`` (inside
    ``Compose`` too), its base env, and the sub-envs of a ``SerialEnv``, so a
    check on the env a run is given also sees what each sub-env wraps. Where
    is a path from ``env``: ``"env.transform[1]"``, ``"env.base_env.sub_env[0].base_env"``.

    A ``SerialEnv`` creates its sub-envs when it starts (its first reset,
    step or seed): with ``start=True`` a ``SerialEnv`` that has not started is
    started here, which creates them and neither resets nor steps them. The
    sub-envs of a ``ParallelEnv`` live in its worker processes and are not
    walked.

    Args:
        env (EnvBase): the outermost env.
        kind (type or tuple of types): what to list, e.g. a transform class
            or ``GymWrapper``.

    Keyword Args:
        start (bool, optional): start ``SerialEnv`` s that have not started.
            Defaults to ``False``.

    Returns:
        a list of ``(where, item)`` pairs, outermost first.

    Examples:
        >>> from torchrl.envs import SerialEnv, StepCounter
        >>> from torchrl_hgg.testing import make_point_env
        >>> env = TransformedEnv(SerialEnv(2, make_point_env), StepCounter())
        >>> [where for where, _ in find_in_env_stack(env, (StepCounter, DoubleToFloat), start=True)]
        ['env.transform', 'env.base_env.sub_env[0].transform', 'env.base_env.sub_env[1].transform']
    """
    found = []

    def visit(item, where: str) -> None:
        if isinstance(item, kind):
            found.append((where, item))
        if isinstance(item, Compose):
            for index, transform in enumerate(item.transforms):
                visit(transform, f"{where}[{index}]")
        elif isinstance(item, TransformedEnv):
            visit(item.transform, f"{where}.transform")
            visit(item.base_env, f"{where}.base_env")
        elif isinstance(item, SerialEnv):
            if start and item.is_closed:
                item.start()
            if not item.is_closed:
                for index, sub_env in enumerate(item._envs):
                    visit(sub_env, f"{where}.sub_env[{index}]")

    visit(env, "env")
    return found


def check_terminal_observations(env) -> None:
    """Raises if ``env`` steps a gymnasium vector env that zero-fills terminal observations.

    With a vector env that resets its envs itself (``GymEnv(id,
    num_envs=N)``, any ``autoreset_mode`` but ``DISABLED``), the
    ``("next", ...)`` observation of an episode's last step is not the real
    last state (zeros, or the next episode's first state): HER would relabel with fake goals and the HGG pool would
    keep trajectories ending at the origin. :func:`make_goal_env`, a
    ``SerialEnv`` / ``ParallelEnv`` of single envs, or a vector env with
    ``autoreset_mode=DISABLED`` keep the real last state. The whole stack is
    checked, the sub-envs of a ``SerialEnv`` included (it is started if it has
    not, see :func:`find_in_env_stack`).

    Examples:
        >>> import gymnasium as gym
        >>> from torchrl.envs import GymWrapper
        >>> import torchrl_hgg.testing
        >>> check_terminal_observations(make_goal_env("torchrl_hgg/PointGoal-v0", num_envs=2))
        >>> vector = gym.vector.SyncVectorEnv([lambda: gym.make("torchrl_hgg/PointGoal-v0")] * 2,
        ...                                   autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        >>> check_terminal_observations(GymWrapper(vector))
        Traceback (most recent call last):
        ...
        ValueError: this env steps a gymnasium SyncVectorEnv with autoreset_mode=SAME_STEP, ...
    """
    for where, wrapper in find_in_env_stack(env, GymWrapper, start=True):
        vector = wrapper._env
        mode = getattr(vector, "autoreset_mode", None)
        resets_itself = mode is not gym.vector.AutoresetMode.DISABLED
        if isinstance(vector, gym.vector.VectorEnv) and resets_itself:
            raise ValueError(
                f"this env steps a gymnasium {type(vector).__name__} with autoreset_mode="
                f"{getattr(mode, 'name', mode)}, which replaces the last observation of every "
                "episode (fake HER goals, pool trajectories that do not end where the episode "
                f"did), in {where}. Build it with "
                "torchrl_hgg.make_env / make_goal_env, a SerialEnv or ParallelEnv of single envs, "
                "or a vector env with autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED."
            )


def make_reward_fn(env_id: str, **gym_kwargs):
    """The env's sparse goal reward as a vectorised torch function.

    Returns ``reward_fn(achieved_goal, desired_goal) -> reward`` that evaluates
    the simulator's own ``compute_reward`` on batches of any leading shape in one
    call, so HER relabelling and goal swapping score goals exactly as the env
    does. Success is ``reward == 0`` for every env of this package.

    Examples:
        >>> import torch, torchrl_hgg
        >>> reward_fn = make_reward_fn("FetchReach-v4")
        >>> reward_fn(torch.zeros(4, 3), torch.zeros(4, 3))
        tensor([0., 0., 0., 0.])
    """
    _check_registered(env_id)
    unwrapped = gym.make(env_id, **gym_kwargs).unwrapped

    def reward_fn(achieved_goal: torch.Tensor, desired_goal: torch.Tensor) -> torch.Tensor:
        achieved = achieved_goal.detach().cpu().double().numpy()
        desired = desired_goal.detach().cpu().double().numpy()
        lead = achieved.shape[:-1]
        reward = unwrapped.compute_reward(
            achieved.reshape(-1, achieved.shape[-1]), desired.reshape(-1, desired.shape[-1]), None
        )
        # Adding 0.0 turns the simulators' "-0." (negated boolean) into a plain 0.
        reward = torch.as_tensor(reward, dtype=torch.float32).reshape(lead) + 0.0
        return reward.to(achieved_goal.device)

    return reward_fn


def gym_envs(env: EnvBase) -> list[gym.Env]:
    """The gymnasium envs inside a TorchRL env of :func:`make_goal_env`, under any transforms.

    Examples:
        >>> import torchrl_hgg.testing
        >>> [type(e.unwrapped).__name__ for e in gym_envs(make_goal_env("torchrl_hgg/PointGoal-v0", 2))]
        ['PointGoalEnv', 'PointGoalEnv']
    """
    base = _innermost(env)
    if not isinstance(base, _GoalGymWrapper):
        raise ValueError(
            f"expected an env of make_goal_env / make_env, got {type(env).__name__} over "
            f"{type(base).__name__}."
        )
    return list(getattr(base._env, "envs", [base._env]))


def env_rng_states(env: EnvBase) -> list[dict]:
    """The random states of the gymnasium envs inside ``env`` (one per copy), for a checkpoint.

    An env's resets draw from its own ``np_random`` after the first seeded one:
    restoring these states with :func:`set_env_rng_states` continues its episodes
    where they were, in this process or in another one's copy of ``env``.

    Examples:
        >>> import torchrl_hgg.testing
        >>> env = make_goal_env("torchrl_hgg/PointGoal-v0", num_envs=2, seed=0)
        >>> states = env_rng_states(env)
        >>> first = env.reset()["desired_goal"]
        >>> set_env_rng_states(env, states)
        >>> bool((env.reset()["desired_goal"] == first).all())
        True
    """
    return [e.unwrapped.np_random.bit_generator.state for e in gym_envs(env)]


def set_env_rng_states(env: EnvBase, states: list[dict]) -> None:
    """Restores the random states :func:`env_rng_states` read (as many as ``env`` has copies)."""
    for e, state in zip(gym_envs(env), states, strict=True):
        e.unwrapped.np_random.bit_generator.state = state
