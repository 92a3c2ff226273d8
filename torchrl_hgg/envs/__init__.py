"""The paper's task distributions as gymnasium and TorchRL environments."""

from torchrl_hgg.envs.make import (
    check_terminal_observations,
    env_rng_states,
    gym_envs,
    make_goal_env,
    make_reward_fn,
    set_env_rng_states,
)
from torchrl_hgg.envs.tasks import (
    DISTRIBUTIONS,
    TASK_SPECS,
    TASKS,
    GoalKind,
    TaskSpec,
    env_id,
    make_env,
    register_tasks,
    task_spec,
)

register_tasks()

__all__ = [
    "DISTRIBUTIONS",
    "TASKS",
    "TASK_SPECS",
    "GoalKind",
    "TaskSpec",
    "check_terminal_observations",
    "task_spec",
    "env_id",
    "env_rng_states",
    "gym_envs",
    "make_env",
    "make_goal_env",
    "make_reward_fn",
    "register_tasks",
    "set_env_rng_states",
]
