"""Test episodes in place and in a worker process: the same figures, the same random streams."""

import functools

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import RenameTransform, TransformedEnv

from torchrl_hgg import Evaluator, evaluate, make_actor_critic
from torchrl_hgg.testing import make_point_env

HORIZON = 20


def steer(gain: float = 10.0) -> TensorDictModule:
    """Moves the point toward its goal: ``gain=10`` reaches it, a smaller gain closes a
    fraction ``gain / 10`` of the gap each step."""
    return TensorDictModule(
        lambda obs, goal: (gain * (goal - obs)).clamp(-1, 1),
        in_keys=["observation", "desired_goal"],
        out_keys=["action"],
    )


def test_evaluate_scores_the_last_step():
    env = make_point_env(num_envs=4, seed=0)
    assert evaluate(env, steer(), HORIZON) == (1.0, 0.0)
    # 0.966^20: half of the gap of about 1 is left, short of the success radius.
    success, distance = evaluate(env, steer(gain=0.34), HORIZON)
    assert success == 0.0 and 0.3 < distance < 0.7


def test_evaluate_reads_the_keys_it_is_given():
    env = TransformedEnv(
        make_point_env(num_envs=4, seed=0),
        RenameTransform(["is_success", "achieved_goal"], ["solved", "reached"], create_copy=True),
    )
    keys = dict(success_key="solved", achieved_goal_key="reached")
    assert evaluate(env, steer(), HORIZON, **keys) == (1.0, 0.0)
    assert Evaluator(env, steer(), HORIZON, **keys).rng_states()  # the renamed env's streams
    with pytest.raises(KeyError):
        evaluate(env, steer(), HORIZON, success_key="missing")


def test_in_place_evaluator_restores_its_streams_and_checks_calls():
    evaluator = Evaluator(make_point_env(num_envs=4, seed=0), steer(0.34), HORIZON)
    with pytest.raises(RuntimeError, match="before submit"):
        evaluator.result()
    states = evaluator.rng_states()
    evaluator.submit()
    with pytest.raises(RuntimeError, match="again before result"):
        evaluator.submit()
    first = evaluator.result()
    evaluator.submit()
    assert evaluator.result() != first  # the next test episodes start elsewhere
    evaluator.set_rng_states(states)
    evaluator.submit()
    assert evaluator.result() == first


def test_bad_arguments_raise():
    env = make_point_env(num_envs=2, seed=0)
    with pytest.raises(ValueError, match="create_env_fn"):
        Evaluator(env, steer(), HORIZON, background=True)
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        Evaluator(env, steer(), 0)
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        Evaluator(env, steer(), HORIZON, threads=0)


def test_background_evaluation_gives_the_in_place_figures():
    torch.manual_seed(0)
    actor = make_actor_critic(2, 2, 2, hidden_sizes=(16,)).actor
    create_env = functools.partial(make_point_env, num_envs=4, seed=3)
    here = Evaluator(create_env(), actor, HORIZON)
    worker = Evaluator(create_env(), actor, HORIZON, background=True, create_env_fn=create_env)
    try:
        for _ in range(2):
            before = here.rng_states()
            assert worker.rng_states() == before
            here.submit()
            worker.submit()
            # While it runs, a checkpoint gets the states the evaluation started from.
            assert worker.rng_states() == before
            # The worker evaluates the actor as submitted, not as it is now.
            with torch.no_grad():
                for parameter in actor.parameters():
                    parameter.add_(0.1)
            assert worker.result() == here.result()
        assert worker.rng_states() == here.rng_states()
    finally:
        worker.close()
    assert not worker._process.is_alive()


def test_an_episode_that_ends_early_is_scored_at_its_own_end():
    """A terminating env is reset inside the rollout: its last step belongs to the next
    episode (issue #42). Success at termination must count."""
    from tensordict.nn import TensorDictModule

    from torchrl_hgg.envs.make import make_goal_env
    from torchrl_hgg.testing import POINT_GOAL_ID

    steer = TensorDictModule(
        lambda obs, goal: ((goal - obs) / 0.1).clamp(-1, 1), ["observation", "desired_goal"],
        ["action"],
    )  # fmt: skip
    env = make_goal_env(POINT_GOAL_ID, num_envs=4, seed=0, terminate_on_success=True)
    success, distance = evaluate(env, steer, horizon=20)
    assert success == 1.0 and distance < 0.1
