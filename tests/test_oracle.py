"""The success-rate oracle: exact and shared estimators against an analytic rate on the point env."""

import math

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_hgg.oracle import SuccessRateOracle
from torchrl_hgg.testing import make_point_env, point_reward_fn


def reach():
    # Heads straight for its goal at full speed; the point cannot leave [-1, 1]^2.
    return TensorDictModule(
        lambda o, g: (10 * (g - o)).clamp(-1, 1), ["observation", "desired_goal"], ["action"]
    )


def oracle(**kwargs):
    options = {"radius": 0.3, "horizon": 20, "generator": torch.Generator().manual_seed(0)}
    return SuccessRateOracle(
        reach(), make_point_env(num_envs=50, seed=0), point_reward_fn(), **(options | kwargs)
    )


# Around (1, 0) with radius 0.3 a goal g' is reached iff g'_x <= 1.1 (the point stops at
# x = 1, success within 0.1): the disc minus its segment beyond x = 1.1.
SEGMENT = 0.09 * math.acos(1 / 3) - 0.1 * math.sqrt(0.08)
EDGE_RATE = 1 - SEGMENT / (math.pi * 0.09)


def test_exact_estimator_agrees_with_the_analytic_rate():
    judge = oracle(samples=200)
    rates = judge.success_rate(torch.tensor([[0.0, 0.0], [1.0, 0.0], [3.0, 3.0]]))
    assert rates[0] == 1.0 and rates[2] == 0.0
    assert judge.ball_counts.tolist() == [200, 200, 200]
    # 200 samples: 0.08 is almost four standard errors of the edge rate.
    assert float(rates[1]) == pytest.approx(EDGE_RATE, abs=0.08)


def test_shared_estimator_agrees_with_the_analytic_rate():
    judge = oracle(estimator="shared", shared_rollouts=1000)
    # The shared box spans both balls, so about half of its rollouts land in each.
    rates = judge.success_rate(torch.tensor([[0.6, 0.0], [1.0, 0.0]]))
    assert int(judge.ball_counts.min()) >= 300
    assert rates[0] == 1.0
    assert float(rates[1]) == pytest.approx(EDGE_RATE, abs=0.06)
    assert judge.success_rate(torch.tensor([[3.0, 3.0]])).tolist() == [0.0]


def test_env_steps_count_every_rollout_padding_included():
    exact = oracle(samples=30)
    exact.success_rate(torch.zeros(2, 2))  # 60 rollouts: two batches of 50
    assert exact.env_steps == 2 * 50 * 20
    shared = oracle(estimator="shared", shared_rollouts=120)
    shared.success_rate(torch.zeros(5, 2))  # 120 rollouts whatever the number of goals
    assert shared.env_steps == 3 * 50 * 20
    assert shared.seconds > 0 and oracle().seconds == 0.0


def test_rollouts_explore_toward_the_given_goals():
    # A goal off the box on one side is reached only when written over the env's own goal.
    single = oracle(samples=1, radius=1e-6)
    goals = torch.tensor([[-0.9, 0.9], [0.9, -0.9]])
    assert single.rollout_success(goals).tolist() == [True, True]
    assert single.rollout_success(goals[:1] + 5).tolist() == [False]


def test_ball_dims_keep_the_other_coordinates():
    # A ball in x only around (1, 0.6): every g' keeps y = 0.6, so the edge rule is 1-D.
    line = oracle(ball_dims=(0,), samples=500)
    rate = float(line.success_rate(torch.tensor([[1.0, 0.6]])))
    assert rate == pytest.approx((0.1 + 0.3) / 0.6, abs=0.07)  # g'_x in [0.7, 1.1] of [0.7, 1.3]


def test_shared_estimator_scores_each_ball_by_the_rollouts_it_caught(monkeypatch):
    sparse = oracle(estimator="shared", shared_rollouts=8, radius=0.3)
    rolled_out = []
    reached = sparse.rollout_success

    def record(goals):
        rolled_out.append(goals.clone())
        return reached(goals)

    monkeypatch.setattr(sparse, "rollout_success", record)
    goals = torch.tensor([[-0.7, -0.7], [0.7, 0.7], [0.0, 0.0]])
    rates = sparse.success_rate(goals)
    caught = torch.cdist(goals, rolled_out[0]) <= 0.3
    assert sparse.ball_counts.tolist() == caught.sum(-1).tolist()
    # Every goal in the box is reached: a ball is 1 if it caught a rollout, unknown if not.
    assert caught.sum(-1).min() == 0 < caught.sum(-1).max()  # this seed has both cases
    expected = torch.where(caught.any(-1), 1.0, float("nan"))
    torch.testing.assert_close(rates, expected, equal_nan=True)


def test_shared_estimator_refuses_goals_that_differ_outside_the_ball():
    line = oracle(estimator="shared", shared_rollouts=50, ball_dims=(0,))
    line.success_rate(torch.tensor([[0.0, 0.6], [0.5, 0.6]]))  # same y: one shared set serves
    with pytest.raises(
        ValueError, match=r"must agree outside ball_dims \[0\] \(on coordinates \[1\]\)"
    ):
        line.success_rate(torch.tensor([[0.0, 0.6], [0.5, -0.6]]))


def test_state_dict_restores_the_ball_sampler():
    first = oracle(samples=10)
    state = first.state_dict()
    rates = first.success_rate(torch.tensor([[1.0, 0.0]]))
    again = oracle(samples=10, generator=torch.Generator().manual_seed(123))
    again.load_state_dict(state)
    assert again.env_steps == 0 and again.seconds == 0.0
    assert torch.equal(again.generator.get_state(), state["generator"])
    torch.testing.assert_close(again.success_rate(torch.tensor([[1.0, 0.0]])), rates)
    older = {key: value for key, value in first.state_dict().items() if key != "seconds"}
    again.load_state_dict(older)  # a checkpoint from before the oracle kept its seconds
    assert again.seconds == 0.0 and again.env_steps == first.env_steps
    with pytest.raises(ValueError, match="both have a generator or neither: saved with"):
        oracle(generator=None).load_state_dict(state)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"radius": 0.0}, "radius must be > 0"),
        ({"horizon": 0}, "horizon must be a positive integer"),
        ({"estimator": "cheap"}, "Unknown estimator 'cheap'"),
        ({"samples": 0}, "samples must be a positive integer"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        oracle(**kwargs)


def test_bad_env_goals_and_dims():
    with pytest.raises(ValueError, match="one batch dimension"):
        SuccessRateOracle(reach(), make_point_env(seed=0), point_reward_fn(), radius=0.1, horizon=5)
    with pytest.raises(ValueError, match=r"shape \[n, goal_dim\]"):
        oracle().success_rate(torch.zeros(2))
    for dims in ((2,), (), (0, 0), (-1,)):
        with pytest.raises(
            ValueError, match=r"ball_dims must be distinct goal coordinates in \[0, 2\)"
        ):
            oracle(ball_dims=dims).success_rate(torch.zeros(1, 2))
