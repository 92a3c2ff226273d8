import itertools
import math
from fractions import Fraction

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from torchrl_hgg.matching import (
    _exact_integer_weights,
    assignment_distance,
    bipartite_matching,
    task_set_distance,
)


def exact_total(cost, columns):
    cost = np.asarray(cost, dtype=np.float64)
    return math.fsum(cost[np.arange(cost.shape[0]), np.asarray(columns)])


def brute_force_total(cost):
    rows, cols = cost.shape
    return min(exact_total(cost, perm) for perm in itertools.permutations(range(cols), rows))


def check_valid(cost, matched):
    assert matched.dtype == torch.long
    assert matched.shape == (cost.shape[0],)
    assert len(set(matched.tolist())) == cost.shape[0]
    assert matched.min() >= 0 and matched.max() < cost.shape[1]


@pytest.mark.parametrize("shape", [(1, 1), (1, 5), (2, 2), (3, 5), (3, 10), (4, 4), (4, 7), (5, 6)])
def test_equals_brute_force(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        cost = rng.normal(size=shape)
        matched = bipartite_matching(cost)
        check_valid(cost, matched)
        assert exact_total(cost, matched) == brute_force_total(cost)


def test_brute_force_with_ties_and_integers():
    rng = np.random.default_rng(1)
    for _ in range(10):
        cost = rng.integers(0, 3, size=(4, 6)).astype(np.float64)
        matched = bipartite_matching(cost)
        check_valid(cost, matched)
        assert exact_total(cost, matched) == brute_force_total(cost)


def test_tiny_differences_on_large_magnitudes():
    # Costs 1e6 + k * 1e-9: differences 15 orders of magnitude below the values,
    # only just above float64 resolution there (1.2e-10).
    rng = np.random.default_rng(2)
    for _ in range(10):
        cost = 1e6 + 1e-9 * rng.integers(0, 5, size=(4, 6))
        matched = bipartite_matching(cost)
        assert exact_total(cost, matched) == brute_force_total(cost)


def test_differences_below_float_resolution_of_the_totals():
    # Both assignments total 1.0 in float64; exactly, [1, 0] costs 1e-300 more.
    # Rounding to any fixed integer grid would see a tie.
    cost = np.array([[1.0, 1.0], [1e-300, 0.0]])
    assert bipartite_matching(cost).tolist() == [0, 1]
    assert bipartite_matching(cost[:, ::-1].copy()).tolist() == [1, 0]


def test_exact_integer_weights_share_one_exact_scale():
    values = np.array([0.0, 1.5, -0.25, 3e-10, 1e20, -7.0, 2.0**-1074, 1e300])
    weights = _exact_integer_weights(values)
    assert [w == 0 for w in weights] == [v == 0 for v in values]
    # One common scale: every ratio of two values is exactly the ratio of their integers.
    ratios = {Fraction(v) / Fraction(w) for v, w in zip(values.tolist(), weights, strict=True) if w}
    assert len(ratios) == 1
    # The scale is a power of two and no smaller than needed (some integer is odd).
    (scale,) = ratios
    assert scale.numerator == 1 or scale.denominator == 1
    assert any(w % 2 for w in weights)


@pytest.mark.parametrize("shape", [(50, 1000), (30, 30), (1, 100), (20, 40), (10, 200)])
def test_matches_scipy_optimum(shape):
    rng = np.random.default_rng(shape[0] * 7 + shape[1])
    cost = rng.random(shape)
    matched = bipartite_matching(torch.as_tensor(cost))
    check_valid(cost, matched)
    rows, cols = linear_sum_assignment(cost)
    assert exact_total(cost, matched) <= exact_total(cost, cols[np.argsort(rows)]) + 1e-12
    assert exact_total(cost, matched) == pytest.approx(cost[rows, cols].sum(), abs=1e-12)


def test_matches_scipy_with_ties_and_structure():
    rng = np.random.default_rng(3)
    # Many equal costs and targets that all prefer the same few columns.
    cost = rng.integers(0, 4, size=(40, 300)).astype(np.float32)
    cost[:, :10] -= 10.0
    matched = bipartite_matching(cost)
    check_valid(cost, matched)
    rows, cols = linear_sum_assignment(cost)
    assert exact_total(cost, matched) == exact_total(cost, cols)
    big = 1e8 + rng.integers(0, 3, size=(25, 80)) * 1e-7
    rows, cols = linear_sum_assignment(big)
    assert exact_total(big, bipartite_matching(big)) <= exact_total(big, cols)


@pytest.mark.parametrize("shape", [(1, 1), (3, 2), (4, 3), (5, 2), (4, 6)])
def test_capacity_equals_repeated_columns(shape):
    rng = np.random.default_rng(10 + sum(shape))
    for _ in range(5):
        capacity = rng.integers(1, 4, size=shape[1])
        capacity[0] = max(capacity[0], shape[0] - capacity[1:].sum())
        cost = rng.integers(0, 4, size=shape).astype(np.float64) + rng.random(shape)
        matched = bipartite_matching(cost, capacity=capacity)
        assert matched.shape == (shape[0],)
        assert (np.bincount(matched.numpy(), minlength=shape[1]) <= capacity).all()
        repeated = np.repeat(cost, capacity, axis=1)
        assert exact_total(cost, matched) == brute_force_total(repeated)


def test_capacity_large_instance_matches_scipy_on_repeated_columns():
    rng = np.random.default_rng(5)
    cost = rng.random((50, 7))
    capacity = torch.tensor([143, 143, 143, 143, 143, 143, 142])
    matched = bipartite_matching(torch.as_tensor(cost), capacity=capacity)
    rows, cols = linear_sum_assignment(np.repeat(cost, capacity.numpy(), axis=1))
    assert exact_total(cost, matched) == pytest.approx(
        exact_total(np.repeat(cost, capacity.numpy(), axis=1), cols), abs=1e-12
    )


@pytest.mark.parametrize(
    "columns, capacity, message",
    [
        (2, [1, 1], "total capacity 2 is below K=3"),
        (3, [1, 0, 5], "capacity must be >= 1"),
        (3, [1.0, 2.0, 3.0], "integer vector"),
        (3, [1, 2], r"shape \[N=3\]"),
    ],
)
def test_bad_capacity(columns, capacity, message):
    with pytest.raises(ValueError, match=message):
        bipartite_matching(np.zeros((3, columns)), capacity=capacity)


def test_torch_input_keeps_device_and_dtype():
    cost = torch.tensor([[0.0, 1.0], [0.0, 2.0]], dtype=torch.float16)
    matched = bipartite_matching(cost)
    assert matched.tolist() == [1, 0]
    assert matched.device == cost.device


@pytest.mark.parametrize(
    "cost, message",
    [
        (np.zeros((3, 2)), "more rows than columns"),
        (np.zeros((0, 4)), "empty"),
        (np.zeros((2, 0)), "empty"),
        (np.zeros(4), "2-D"),
        (np.zeros((2, 2, 2)), "2-D"),
        (np.array([[0.0, np.nan]]), "NaN"),
        (np.array([[0.0, np.inf], [1.0, -np.inf]]), "infinite"),
        ([["a", "b"]], "numeric"),
    ],
)
def test_bad_input(cost, message):
    with pytest.raises(ValueError, match=message):
        bipartite_matching(cost)


def test_assignment_distance():
    rng = np.random.default_rng(4)
    cost = rng.random((5, 5))
    assert assignment_distance(cost) == pytest.approx(brute_force_total(cost) / 5)
    with pytest.raises(ValueError, match="equal size"):
        assignment_distance(rng.random((2, 3)))


def test_task_set_distance_is_a_permutation_invariant_metric():
    torch.manual_seed(0)
    init, goal = torch.rand(6, 3), torch.rand(6, 3)
    perm = torch.randperm(6)
    assert task_set_distance(init, goal, init[perm], goal[perm]) == pytest.approx(0.0, abs=1e-7)
    shifted = goal + torch.tensor([0.3, 0.4, 0.0])
    # Translating every goal by 0.5 moves the set by at most 0.5.
    assert task_set_distance(init, goal, init, shifted) <= 0.5 + 1e-6
    far = task_set_distance(init, goal, init + 1.0, goal, c=2.0)
    assert far == pytest.approx(2.0 * math.sqrt(3.0), rel=1e-5)
    with pytest.raises(ValueError, match="c must be >= 0"):
        task_set_distance(init, goal, init, goal, c=-1.0)
