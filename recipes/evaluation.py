"""Test episodes of the recipe, run in place or in a worker process beside training.

A cycle's evaluation only reads a snapshot of the actor, so a worker process can
run it while the main process goes on with the next cycle's rollouts and
updates (1.33x less wall-clock per recipe cycle with two free cores,
``benchmarks/overlap.py``). The worker's envs continue the random streams of
the main process's evaluation envs, so the figures are the same as in place;
only the moment they are logged moves.
"""

from __future__ import annotations

import multiprocessing
import traceback

import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from recipes.factories import env_dims, env_rng_states, eval_seed, set_env_rng_states
from torchrl_hgg import make_env
from torchrl_hgg.networks import make_actor_critic


def evaluate(eval_env: EnvBase, actor, horizon: int) -> tuple[float, float]:
    """Deterministic episodes on the target distribution, scored at their last step.

    Returns the success rate and the mean distance between the final achieved
    goal and the target (Euclidean, in goal coordinates).
    """
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = eval_env.rollout(horizon, actor, break_when_any_done=False)
    final = rollout[..., -1]["next"]
    success = final["is_success"].float().mean().item()
    distance = (final["achieved_goal"] - final["desired_goal"]).norm(dim=-1).mean().item()
    return success, distance


def make_evaluator(cfg, eval_env: EnvBase, actor, *, horizon: int) -> Evaluator:
    """The recipe's evaluator: ``eval_episodes`` test episodes, here or in a worker."""
    return Evaluator(
        eval_env,
        actor,
        horizon,
        env_spec=dict(
            task=cfg.task,
            distribution=cfg.distribution,
            num_envs=cfg.eval_episodes,
            seed=eval_seed(cfg),
            hidden_sizes=(cfg.hidden_size,) * cfg.hidden_layers,
        ),
        background=cfg.background_eval,
        threads=cfg.threads,
    )


class Evaluator:
    """Evaluates snapshots of the actor, here or in a worker process.

    Why not ``torchrl.collectors.Evaluator``: the paper's test metric is the
    success at the last step of each of 100 episodes, and a run must give the
    same figures evaluated in place, in the background or after a resume, so
    the evaluation envs' random streams are handed to the worker and saved in
    every checkpoint (:meth:`rng_states`); TorchRL's evaluator reports returns
    and builds its envs inside its own thread or process.

    Args:
        eval_env (EnvBase): the evaluation envs. In the background their random
            streams move to a worker's copy made with ``env_spec``; this env is
            then left unused.
        actor: the live actor; ``submit`` snapshots its ``state_dict``.
        horizon (int): steps per test episode.
        env_spec (dict): ``make_env`` arguments of ``eval_env`` (task,
            distribution, num_envs, seed) and ``hidden_sizes`` of the actor.
        background (bool): evaluate in a worker process.
        threads (int): torch threads of the worker.
    """

    def __init__(self, eval_env, actor, horizon, *, env_spec, background, threads=1):
        self.eval_env, self.actor, self.horizon = eval_env, actor, horizon
        self.background = background
        self._pending = None
        if background:
            context = multiprocessing.get_context("spawn")
            self._conn, child = context.Pipe()
            obs_dim, goal_dim, action_dim, low, high = env_dims(eval_env)
            actor_spec = dict(
                obs_dim=obs_dim,
                goal_dim=goal_dim,
                action_dim=action_dim,
                action_low=low,
                action_high=high,
                hidden_sizes=env_spec["hidden_sizes"],
            )
            make_args = {k: env_spec[k] for k in ("task", "distribution", "num_envs", "seed")}
            self._process = context.Process(
                target=_worker, args=(child, make_args, actor_spec, horizon, threads), daemon=True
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
            self._pending = evaluate(self.eval_env, self.actor, self.horizon)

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
        if not self.background:
            set_env_rng_states(self.eval_env, states)
            return
        self._conn.send(("set_rng", states))
        self._receive()

    def close(self) -> None:
        if self.background and self._process.is_alive():
            self._conn.send(("stop", None))
            self._process.join(timeout=30)

    def _receive(self):
        if not self._conn.poll(600):
            raise RuntimeError("the evaluation worker did not answer within 600 s.")
        kind, value = self._conn.recv()
        if kind == "error":
            raise RuntimeError(f"the evaluation worker failed:\n{value}")
        return value


def _worker(conn, make_args, actor_spec, horizon, threads) -> None:
    torch.set_num_threads(threads)
    env = make_env(**make_args)
    actor = make_actor_critic(**actor_spec).actor
    while True:
        command, value = conn.recv()
        try:
            if command == "stop":
                break
            if command == "evaluate":
                actor.load_state_dict(value)
                conn.send(("ok", evaluate(env, actor, horizon)))
            elif command == "get_rng":
                conn.send(("ok", env_rng_states(env)))
            elif command == "set_rng":
                set_env_rng_states(env, value)
                conn.send(("ok", None))
        except Exception:  # the main process re-raises it with this traceback
            conn.send(("error", traceback.format_exc()))
    env.close()
