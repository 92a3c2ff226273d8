"""Test episodes of a goal-conditioned actor, run in place or in a worker process beside training.

An evaluation only reads a snapshot of the actor, so a worker process can run
it while the main process goes on with the next cycle's rollouts and updates
(1.33x less wall-clock per recipe cycle with two free cores,
``benchmarks/overlap.py``). The worker's envs continue the random streams of
the main process's evaluation envs, so the figures are the same as in place;
only the moment they are read moves.
"""

from __future__ import annotations

import copy
import multiprocessing
import traceback
from collections.abc import Callable

import torch
from tensordict import NestedKey
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_hgg._validation import check_positive_int
from torchrl_hgg.envs.make import env_rng_states, set_env_rng_states

# A worker that has not answered by then is stuck (an evaluation takes seconds).
_ANSWER_TIMEOUT_S = 600


def evaluate(
    eval_env: EnvBase,
    actor: TensorDictModuleBase,
    horizon: int,
    *,
    success_key: NestedKey = "is_success",
    achieved_goal_key: NestedKey = "achieved_goal",
    desired_goal_key: NestedKey = "desired_goal",
    done_key: NestedKey = "done",
) -> tuple[float, float]:
    """Success rate and final goal distance of deterministic episodes, scored at their last step.

    Rolls ``eval_env`` out for ``horizon`` steps with ``actor`` under
    ``ExplorationType.DETERMINISTIC`` and averages, over its batch, the success
    flag of each episode's last step (its first ``("next", done_key)``, else
    the rollout's last step: an env that ends an episode early is scored
    there, not on the episode the rollout starts after it) and the Euclidean
    distance between the achieved and the desired goal there: the paper's test
    metric.

    Args:
        eval_env (EnvBase): goal-conditioned env on the target distribution, a
            batch of test episodes or one.
        actor (TensorDictModuleBase): the policy.
        horizon (int): steps per test episode.

    Keyword Args:
        success_key (NestedKey, optional): Defaults to ``"is_success"``.
        achieved_goal_key (NestedKey, optional): Defaults to ``"achieved_goal"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        done_key (NestedKey, optional): the end-of-episode flag inside ``"next"``.
            Defaults to ``"done"``.

    Returns:
        the success rate and the mean final goal distance, as Python floats.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_hgg.testing import make_point_env
        >>> steer = TensorDictModule(lambda obs, goal: ((goal - obs) / 0.1).clamp(-1, 1),
        ...                          in_keys=["observation", "desired_goal"], out_keys=["action"])
        >>> evaluate(make_point_env(num_envs=4, seed=0), steer, horizon=20)
        (1.0, 0.0)
    """
    success, distance = _final_scores(
        eval_env, actor, horizon, success_key, achieved_goal_key, desired_goal_key, done_key
    )
    return success.mean().item(), distance.mean().item()


def evaluate_seeds(
    eval_env: EnvBase,
    actor: TensorDictModuleBase,
    horizon: int,
    seeds: int,
    *,
    success_key: NestedKey = "is_success",
    achieved_goal_key: NestedKey = "achieved_goal",
    desired_goal_key: NestedKey = "desired_goal",
    done_key: NestedKey = "done",
) -> tuple[list[float], list[float]]:
    """:func:`evaluate` of S stacked seeds in one rollout: each seed's success rate and distance.

    ``eval_env`` holds the seeds' test envs seed-major (``seeds`` equal blocks)
    and ``actor`` acts for all of them (e.g.
    :meth:`StackedDDPG.actor_module <torchrl_hgg.stacking.StackedDDPG.actor_module>`);
    seed ``s``'s figures are those of its own block, scored as :func:`evaluate`
    scores them.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_hgg.testing import make_point_env
        >>> steer = TensorDictModule(lambda obs, goal: ((goal - obs) / 0.1).clamp(-1, 1),
        ...                          in_keys=["observation", "desired_goal"], out_keys=["action"])
        >>> evaluate_seeds(make_point_env(num_envs=4, seed=0), steer, horizon=20, seeds=2)
        ([1.0, 1.0], [0.0, 0.0])
    """
    seeds = check_positive_int("seeds", seeds)
    success, distance = _final_scores(
        eval_env, actor, horizon, success_key, achieved_goal_key, desired_goal_key, done_key
    )
    if success.numel() % seeds:
        raise ValueError(
            f"{success.numel()} test envs do not split into {seeds} seeds' equal blocks."
        )
    return (
        success.reshape(seeds, -1).mean(-1).tolist(),
        distance.reshape(seeds, -1).mean(-1).tolist(),
    )


def _final_scores(
    eval_env, actor, horizon, success_key, achieved_goal_key, desired_goal_key, done_key
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each test episode's success flag and final goal distance, in env order."""
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = eval_env.rollout(horizon, actor, break_when_any_done=False)
    rollout = rollout.reshape(-1, rollout.shape[-1])  # one env has no batch dimension
    # An episode that ends early (a terminating env) is scored at its own end: the
    # rollout resets it there and goes on with a new episode.
    done = rollout.get(("next", done_key)).reshape(*rollout.shape, -1).any(-1)
    done[:, -1] = True
    end = done.float().argmax(-1)
    final = rollout[torch.arange(rollout.shape[0]), end]["next"]
    success = final[success_key].float().reshape(-1)
    distance = (final[achieved_goal_key] - final[desired_goal_key]).norm(dim=-1).reshape(-1)
    return success, distance


class Evaluator:
    """Evaluates snapshots of an actor (:func:`evaluate`), here or in a worker process.

    :meth:`submit` starts evaluating the actor as it is at that moment and
    :meth:`result` returns its success rate and final goal distance. In the
    background the snapshot (its ``state_dict``) goes to a spawned worker that
    rolls out its own copy of the evaluation envs, so training can go on
    meanwhile; the worker continues their random streams, so the figures are
    those of an evaluation in place. :meth:`rng_states` and
    :meth:`set_rng_states` save and restore those streams with a run's
    checkpoint: a run then gives the same figures evaluated in place, in the
    background or after a resume.

    Why not ``torchrl.collectors.Evaluator``: the paper's test metric is the
    success at the last step of each test episode, not a return, and the
    evaluation envs' random streams must move to the worker and into every
    checkpoint, while TorchRL's evaluator builds its envs inside its own thread
    or process.

    Args:
        eval_env (EnvBase): the evaluation envs, of :func:`~torchrl_hgg.make_env`
            or :func:`~torchrl_hgg.make_goal_env` (their random streams are
            those of its gymnasium envs). In the background their streams move
            to the worker's copy and this env is left unused.
        actor (TensorDictModuleBase): the live actor; :meth:`submit` snapshots
            it. In the background the worker gets a copy of it (so it must be
            picklable) on CPU, moved to its env's device.
        horizon (int): steps per test episode.

    Keyword Args:
        background (bool, optional): evaluate in a worker process. Defaults
            to ``False``.
        create_env_fn (callable, optional): builds, in the worker, envs like
            ``eval_env`` (same kind and batch size); picklable, e.g. a
            ``functools.partial`` of :func:`~torchrl_hgg.make_env`. Needed
            with ``background=True``. Defaults to ``None``.
        threads (int, optional): torch threads of the worker. Defaults to ``1``.
        success_key (NestedKey, optional): Defaults to ``"is_success"``.
        achieved_goal_key (NestedKey, optional): Defaults to ``"achieved_goal"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.

    Examples:
        >>> import torch
        >>> from torchrl_hgg import Evaluator, make_actor_critic
        >>> from torchrl_hgg.testing import make_point_env
        >>> actor = make_actor_critic(2, 2, 2, hidden_sizes=(16,)).actor
        >>> evaluator = Evaluator(make_point_env(num_envs=4, seed=0), actor, horizon=20)
        >>> states = evaluator.rng_states()  # where the next test episodes start from
        >>> evaluator.submit()
        >>> first = evaluator.result()
        >>> evaluator.set_rng_states(states)
        >>> evaluator.submit()
        >>> evaluator.result() == first
        True
        >>> evaluator.close()
    """

    def __init__(
        self,
        eval_env: EnvBase,
        actor: TensorDictModuleBase,
        horizon: int,
        *,
        background: bool = False,
        create_env_fn: Callable[[], EnvBase] | None = None,
        threads: int = 1,
        success_key: NestedKey = "is_success",
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
    ):
        if not isinstance(background, bool):
            raise ValueError(f"background must be a bool, got {background!r}.")
        if background and not callable(create_env_fn):
            raise ValueError(
                "background=True needs create_env_fn, a picklable callable that builds the "
                f"worker's copy of eval_env; got {create_env_fn!r}."
            )
        threads = check_positive_int("threads", threads)
        self.eval_env, self.actor = eval_env, actor
        self.horizon = check_positive_int("horizon", horizon)
        self.background = background
        self._keys = dict(
            success_key=success_key,
            achieved_goal_key=achieved_goal_key,
            desired_goal_key=desired_goal_key,
        )
        self._pending = None
        if background:
            context = multiprocessing.get_context("spawn")
            self._conn, child = context.Pipe()
            # A copy: pickling for the worker moves a tensor's storage to shared memory,
            # which would tie the live actor's parameters to the worker's.
            snapshot = copy.deepcopy(actor).cpu()
            self._process = context.Process(
                target=_worker,
                args=(child, create_env_fn, snapshot, self.horizon, self._keys, threads),
                daemon=True,
            )
            self._process.start()
            child.close()
            self.set_rng_states(env_rng_states(eval_env))

    def submit(self) -> None:
        """Starts evaluating the actor as it is now."""
        if self._pending is not None:
            raise RuntimeError("submit() called again before result().")
        if self.background:
            # A checkpoint taken while this evaluation runs records where it started.
            self._states_before = self.rng_states()
            state = {k: v.detach().cpu().clone() for k, v in self.actor.state_dict().items()}
            self._conn.send(("evaluate", state))
            self._pending = True
        else:
            self._pending = evaluate(self.eval_env, self.actor, self.horizon, **self._keys)

    def result(self) -> tuple[float, float]:
        """Success rate and final goal distance of the last submitted snapshot."""
        if self._pending is None:
            raise RuntimeError("result() called before submit().")
        pending, self._pending = self._pending, None
        return self._receive() if self.background else pending

    def rng_states(self) -> list[dict]:
        """The evaluation envs' random states; while a background evaluation runs, the
        states it started from (evaluating the same actor from them gives its result)."""
        if not self.background:
            return env_rng_states(self.eval_env)
        if self._pending is not None:
            return self._states_before
        self._conn.send(("get_rng", None))
        return self._receive()

    def set_rng_states(self, states: list[dict]) -> None:
        """Restores the evaluation envs' random states (:meth:`rng_states`)."""
        if not self.background:
            set_env_rng_states(self.eval_env, states)
            return
        self._conn.send(("set_rng", states))
        self._receive()

    def close(self) -> None:
        """Stops the worker process, if any."""
        if self.background and self._process.is_alive():
            self._conn.send(("stop", None))
            self._process.join(timeout=30)

    def _receive(self):
        if not self._conn.poll(_ANSWER_TIMEOUT_S):
            raise RuntimeError(
                f"the evaluation worker did not answer within {_ANSWER_TIMEOUT_S} s."
            )
        try:
            kind, value = self._conn.recv()
        except EOFError:
            raise RuntimeError(
                "the evaluation worker exited (its traceback is on this process's stderr)."
            ) from None
        if kind == "error":
            raise RuntimeError(f"the evaluation worker failed:\n{value}")
        return value


def _worker(conn, create_env_fn, actor, horizon, keys, threads) -> None:
    torch.set_num_threads(threads)
    env = create_env_fn()
    if env.device is not None:
        actor = actor.to(env.device)
    while True:
        command, value = conn.recv()
        try:
            if command == "stop":
                break
            if command == "evaluate":
                actor.load_state_dict(value)
                conn.send(("ok", evaluate(env, actor, horizon, **keys)))
            elif command == "get_rng":
                conn.send(("ok", env_rng_states(env)))
            elif command == "set_rng":
                set_env_rng_states(env, value)
                conn.send(("ok", None))
        except Exception:  # the main process re-raises it with this traceback
            conn.send(("error", traceback.format_exc()))
    env.close()
