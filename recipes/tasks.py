"""Which env a run trains on: one of the paper's task distributions or any gymnasium goal-env id.

``task=FetchPush distribution=interval`` names one of the paper's task
distributions (``torchrl_hgg/envs/tasks.py``, whose :class:`TaskSpec` states
its facts). Any other ``task`` is read as a registered gymnasium goal-env id
(``task=PointMaze_UMaze-v3``, ``task=FetchPush-v4``), made with the run's
``env_kwargs`` and the simulator's own distribution (``distribution=standard``):
its facts (horizon, goal size, reward range, success signal) are read off the
env itself by :func:`torchrl_hgg.env_contract.check_goal_env`, and each can be
overridden by a recipe key.
"""

from __future__ import annotations

import functools
import json

import gymnasium as gym
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_hgg import TASKS, make_goal_env, make_reward_fn
from torchrl_hgg.env_contract import GoalEnvError, check_goal_env
from torchrl_hgg.envs.tasks import GoalKind, TaskSpec, task_spec
from torchrl_hgg.rewards import RewardRange, SuccessFromReward, reward_range_of

# EBP's cap of a step's energy gain for a gymnasium id: the Fetch tasks' (appendix C).
GYM_ENERGY_CLIP = 0.5
# The success flags gymnasium goal envs put in their step info, in the order they are tried.
SUCCESS_INFO_KEYS = ("is_success", "success")


def is_gym_id(cfg) -> bool:
    """Whether ``cfg.task`` is a gymnasium id rather than one of the paper's tasks."""
    return cfg.task not in TASKS


def env_kwargs(cfg) -> dict:
    """The run's keyword arguments of ``gymnasium.make`` (a gymnasium id's only), as plain
    Python values (a maze map from the command line arrives as an OmegaConf list)."""
    kwargs = cfg.env_kwargs or {}
    if isinstance(kwargs, DictConfig):
        kwargs = OmegaConf.to_container(kwargs, resolve=True)
    return dict(kwargs)


def run_env_id(cfg) -> str:
    """The gymnasium id the run's envs are made from."""
    if is_gym_id(cfg):
        return cfg.task
    return task_spec(cfg.task, cfg.distribution).env_id


@functools.lru_cache(maxsize=8)
def _success_info_key(env_id: str, kwargs_json: str) -> str | None:
    # A throwaway env, apart from the run's: its reset draws nothing from their streams.
    env = _make(env_id, kwargs_json)
    try:
        env.reset(seed=0)
        info = env.step(env.action_space.sample())[-1]
    finally:
        env.close()
    return next((key for key in SUCCESS_INFO_KEYS if key in info), None)


def success_info_key(cfg) -> str:
    """The step-info key of the env's own success flag (``is_success`` for the paper's tasks)."""
    if not is_gym_id(cfg):
        return "is_success"
    key = _success_info_key(cfg.task, json.dumps(env_kwargs(cfg), sort_keys=True))
    if key is None:
        raise ValueError(
            f"{cfg.task} reports no success flag in its step info (looked for "
            f"{', '.join(SUCCESS_INFO_KEYS)}): the recipe judges test episodes by it."
        )
    return key


def make_run_env(cfg, num_envs: int, seed: int, device: str = "cpu"):
    """``num_envs`` envs of the run's task, float32, seeded, with the success flag as ``is_success``."""
    return make_goal_env(
        run_env_id(cfg),
        num_envs=num_envs,
        seed=seed,
        device=device,
        success_info_key=success_info_key(cfg),
        **env_kwargs(cfg),
    )


@functools.lru_cache(maxsize=8)
def _gym_facts(env_id: str, kwargs_json: str, success_key: str):
    kwargs = json.loads(kwargs_json)
    probe = make_goal_env(env_id, num_envs=1, success_info_key=success_key, **kwargs)
    try:
        return check_goal_env(probe, make_reward_fn(env_id, **kwargs))
    finally:
        probe.close()


def run_task_spec(cfg) -> TaskSpec:
    """The facts of the run's task: the paper's :class:`TaskSpec`, or one read off a gymnasium id.

    For a gymnasium id: the horizon is the env's time limit (``horizon`` overrides
    it), goals are points of a Euclidean goal space (``"position"``) without a
    height coordinate (EBP then counts kinetic energy only), and HGG's goal noise
    goes on the coordinates of ``goal_noise_dims`` (none by default).
    """
    if not is_gym_id(cfg):
        spec = task_spec(cfg.task, cfg.distribution)
    else:
        try:
            facts = _gym_facts(
                cfg.task, json.dumps(env_kwargs(cfg), sort_keys=True), success_info_key(cfg)
            )
        except GoalEnvError as error:
            raise ValueError(f"task={cfg.task!r}: {error}") from None
        if facts.time_limit is None and cfg.horizon is None:
            raise ValueError(
                f"{cfg.task} states no time limit (max_episode_steps): pass horizon=..."
            )
        spec = TaskSpec(
            task=cfg.task,
            distribution="standard",
            entry_point=str(gym.spec(cfg.task).entry_point),
            kwargs=env_kwargs(cfg),
            horizon=facts.time_limit,
            goal_kind=GoalKind.POSITION,
            goal_noise_dims=(),
            energy_clip=GYM_ENERGY_CLIP,
            height_index=None,
        )
    overrides = {}
    if cfg.horizon is not None and cfg.horizon != spec.horizon and spec.horizon is not None:
        raise ValueError(
            f"horizon={cfg.horizon} but the env ends its episodes after {spec.horizon} steps: "
            "episodes must be whole (docs/env_contract.md). Leave horizon out"
            + (
                ", or change the env's limit with +env_kwargs.max_episode_steps=..."
                if is_gym_id(cfg)
                else "."
            )
        )
    if cfg.horizon is not None:
        overrides["horizon"] = cfg.horizon
    if cfg.goal_noise_dims is not None:
        overrides["goal_noise_dims"] = tuple(cfg.goal_noise_dims)
    if getattr(cfg, "energy_height_index", None) is not None:
        overrides["height_index"] = cfg.energy_height_index
    return TaskSpec(**{**spec.__dict__, **overrides}) if overrides else spec


def run_reward_fn(cfg):
    """The env's sparse goal reward, vectorised (``torchrl_hgg.make_reward_fn``)."""
    return make_reward_fn(run_env_id(cfg), **env_kwargs(cfg))


def run_reward_range(cfg, reward_fn) -> RewardRange:
    """``reward_range`` if given, else the range of the env's own reward (``{-1, 0}`` on the paper's tasks)."""
    if cfg.reward_range is not None:
        return RewardRange.parse(tuple(cfg.reward_range), "reward_range")
    goal = _first_goal(run_env_id(cfg), json.dumps(env_kwargs(cfg), sort_keys=True))
    return reward_range_of(reward_fn, torch.as_tensor(goal, dtype=torch.float32)[None])


def run_success_fn(reward_fn):
    """Success of a step against a goal: the sparse reward at its success value."""
    return SuccessFromReward(reward_fn)


@functools.lru_cache(maxsize=8)
def _first_goal(env_id: str, kwargs_json: str):
    # A real goal of the env (a zero quaternion, say, is no orientation), from a throwaway env.
    env = _make(env_id, kwargs_json)
    try:
        return env.reset(seed=0)[0]["desired_goal"]
    finally:
        env.close()


def goal_dim(cfg) -> int:
    """The size of the run's goals."""
    return len(_first_goal(run_env_id(cfg), json.dumps(env_kwargs(cfg), sort_keys=True)))


def check_registered(task: str) -> None:
    """Raises a ``ValueError`` naming ``task`` unless gymnasium (or gymnasium-robotics) knows it."""
    from torchrl_hgg.envs.make import _check_registered

    _check_registered(task)


def _make(env_id: str, kwargs_json: str) -> gym.Env:
    check_registered(env_id)
    return gym.make(env_id, **json.loads(kwargs_json))
