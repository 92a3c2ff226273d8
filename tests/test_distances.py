import pytest
import torch

from torchrl_hgg.distances import estimate_goal_diameter, euclidean_distance


def test_euclidean_distance_broadcasts():
    a, b = torch.randn(4, 1, 3), torch.randn(1, 5, 3)
    d = euclidean_distance(a, b)
    assert d.shape == (4, 5)
    torch.testing.assert_close(d, torch.cdist(a[:, 0], b[0]))
    assert euclidean_distance(torch.tensor([3.0, 4.0]), torch.zeros(2)) == 5.0


def test_estimate_goal_diameter():
    goals = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
    assert estimate_goal_diameter(goals) == pytest.approx(5.0)
    assert estimate_goal_diameter(goals, distance=lambda a, b: (a - b).abs().sum(-1)) == 7.0
    # More samples than one row block.
    big = torch.randn(2500, 3)
    expected = torch.cdist(big, big).max().item()
    assert estimate_goal_diameter(big) == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="n >= 2"):
        estimate_goal_diameter(torch.zeros(1, 3))
    with pytest.raises(ValueError, match="no distance"):
        estimate_goal_diameter(torch.zeros(4, 3))
