"""Turn registered goal-conditioned gymnasium ids into TorchRL environments."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import gymnasium as gym
import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import DoubleToFloat, EnvBase, TransformedEnv
from torchrl.envs.libs.gym import GymWrapper, default_info_dict_reader

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


def _make_gym(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, **kwargs)


def make_goal_env(
    env_id: str,
    num_envs: int = 1,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    **gym_kwargs,
) -> EnvBase:
    """Wrap a gymnasium goal env (dict observation) as a float32 TorchRL env.

    With ``num_envs > 1`` the copies run in a ``gymnasium.vector.SyncVectorEnv``
    whose autoreset is disabled: TorchRL then resets only the envs it is asked to,
    and the terminal ``("next", ...)`` observation is the real last state (the
    default NEXT_STEP autoreset of ``GymEnv(num_envs=...)`` zero-fills it).

    Args:
        env_id (str): a registered gymnasium id whose observation is a dict with
            ``observation``, ``achieved_goal`` and ``desired_goal``.
        num_envs (int, optional): number of copies; batch size ``[num_envs]``
            when larger than 1. Defaults to ``1``.
        seed (int, optional): seed of the first reset. Defaults to ``None``.
        device (str or torch.device, optional): device of the returned
            tensors. Defaults to ``"cpu"``.
        **gym_kwargs: passed to ``gymnasium.make``.

    Examples:
        >>> import torchrl_hgg
        >>> env = make_goal_env("FetchReach-v4", num_envs=2, seed=0)
        >>> td = env.reset()
        >>> td["desired_goal"].shape, td["desired_goal"].dtype
        (torch.Size([2, 3]), torch.float32)
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}.")
    if num_envs == 1:
        base = _make_gym(env_id, **gym_kwargs)
    else:
        base = gym.vector.SyncVectorEnv(
            [partial(_make_gym, env_id, **gym_kwargs) for _ in range(num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.DISABLED,
        )
    env = GymWrapper(base, device=device)
    batch_shape = () if num_envs == 1 else (num_envs,)
    success_spec = Composite(
        is_success=Unbounded(batch_shape, dtype=torch.float32), shape=batch_shape
    )
    env.set_info_dict_reader(default_info_dict_reader(["is_success"], spec=success_spec))
    env = TransformedEnv(env, DoubleToFloat())
    if seed is not None:
        env.set_seed(seed)
    return env


def check_choice(name: str, value, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ValueError(f"Unknown {name} {value!r}; allowed: {', '.join(allowed)}.")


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
