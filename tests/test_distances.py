import pytest
import torch

from torchrl_hgg.distances import (
    GridGeodesicDistance,
    PolylineDistance,
    estimate_goal_diameter,
    euclidean_distance,
    goal_space_diameter,
)
from torchrl_hgg.envs import env_rng_states, set_env_rng_states
from torchrl_hgg.testing import make_point_env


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


def test_goal_space_diameter_pools_initial_and_desired_goals_of_the_resets():
    env = make_point_env(num_envs=4, seed=0)
    states = env_rng_states(env)
    diameter = goal_space_diameter(env, resets=3)
    set_env_rng_states(env, states)
    resets = [env.reset() for _ in range(3)]
    goals = torch.cat([td[key] for td in resets for key in ("achieved_goal", "desired_goal")])
    assert diameter == estimate_goal_diameter(goals)
    # Starts within 0.05 of (-0.5, 0) and goals within 0.05 of (0.5, 0) per coordinate.
    assert 0.9 < diameter <= (1.1**2 + 0.1**2) ** 0.5
    set_env_rng_states(env, states)
    manhattan = goal_space_diameter(env, resets=3, distance=lambda a, b: (a - b).abs().sum(-1))
    assert manhattan == estimate_goal_diameter(goals, distance=lambda a, b: (a - b).abs().sum(-1))


# A wall like appendix B.3's, in the plane: along x from -0.3 to 0 at y = 0, its
# detour polyline (-0.3, -0.15) -> (0.1, -0.15) -> (0.1, 0.15) -> (-0.3, 0.15).
DETOUR = torch.tensor([[-0.3, -0.15], [0.1, -0.15], [0.1, 0.15], [-0.3, 0.15]])
TARGET = torch.tensor([-0.1, 0.15])


@pytest.mark.parametrize(
    ("goal", "expected", "where"),
    [
        ((-0.1, -0.15), 0.2 + 0.3 + 0.2, "on the line, before the bend"),
        ((0.1, 0.0), 0.15 + 0.2, "on the line, after the first bend"),
        ((0.2, 0.0), 0.1 + 0.15 + 0.2, "beside the line, after the bend"),
        ((-0.1, -0.05), 0.1 + 0.7, "behind the wall, object side"),
        ((-0.1, 0.05), 0.1, "goal side, next to the target"),
        ((-0.1, 0.15), 0.0, "at the target"),
        ((-0.5, -0.15), 0.2 + 0.4 + 0.3 + 0.2, "beyond the line's end"),
    ],
)
def test_polyline_distance_hand_computed(goal, expected, where):
    distance = PolylineDistance(DETOUR)
    assert float(distance(torch.tensor(goal), TARGET)) == pytest.approx(expected, abs=1e-6), where


def test_polyline_distance_is_symmetric_and_broadcasts():
    distance = PolylineDistance(DETOUR)
    a, b = torch.rand(6, 1, 2) - 0.5, torch.rand(1, 4, 2) - 0.5
    pairwise = distance(a, b)
    assert pairwise.shape == (6, 4)
    torch.testing.assert_close(pairwise, distance(b, a))
    loops = torch.tensor([[float(distance(a[i, 0], b[0, j])) for j in range(4)] for i in range(6)])
    torch.testing.assert_close(pairwise, loops)
    with pytest.raises(ValueError, match="V >= 2"):
        PolylineDistance(torch.zeros(1, 2))
    with pytest.raises(ValueError, match="must differ"):
        PolylineDistance(torch.zeros(2, 2))


WALL = torch.tensor([[[-0.3, -0.025], [0.0, 0.025]]])


def detour_around_free_end(a, b, inflation):
    """The exact shortest path from a (below the wall) to b (above) around its +x end."""
    low, high = WALL[0, 0] - inflation, WALL[0, 1] + inflation
    below, above = torch.tensor([high[0], low[1]]), torch.tensor([high[0], high[1]])
    return (a - below).norm(dim=-1) + (above - below).norm() + (b - above).norm(dim=-1)


def test_grid_geodesic_is_straight_in_plain_sight_and_zero_on_itself():
    distance = GridGeodesicDistance([-0.3, -0.35], [0.2, 0.35], WALL, spacing=0.025)
    a = torch.tensor([[-0.2, -0.2], [0.1, -0.3], [-0.1, 0.2]])
    b = torch.tensor([[0.15, -0.1], [0.15, 0.3], [-0.2, 0.3]])
    torch.testing.assert_close(distance(a, b), (a - b).norm(dim=-1))
    torch.testing.assert_close(distance(a, a), torch.zeros(3))


def test_grid_geodesic_goes_around_the_wall_within_its_measured_error():
    inflation = 0.025
    distance = GridGeodesicDistance(
        [-0.3, -0.35], [0.2, 0.35], WALL, spacing=0.025, inflation=inflation, stencil=2
    )
    g = torch.Generator().manual_seed(0)
    below = torch.stack(
        [-0.28 + 0.26 * torch.rand(200, generator=g), -0.1 - 0.2 * torch.rand(200, generator=g)], -1
    )
    above = torch.stack(
        [-0.28 + 0.26 * torch.rand(200, generator=g), 0.1 + 0.2 * torch.rand(200, generator=g)], -1
    )
    exact = detour_around_free_end(below, above, inflation)
    relative_error = (distance(below, above) - exact) / exact
    # The grid can only lengthen a path; benchmarks/distances.py measures this error.
    assert bool((relative_error > -1e-4).all())
    assert float(relative_error.median()) < 0.06
    assert float(relative_error.max()) < 0.15
    # Straight through the wall would be much shorter: the graph did go around.
    assert bool((distance(below, above) > (below - above).norm(dim=-1) + 0.02).all())


def test_grid_geodesic_broadcasts_like_a_pairwise_matrix():
    distance = GridGeodesicDistance([-0.3, -0.35], [0.2, 0.35], WALL, spacing=0.05)
    a, b = torch.rand(5, 1, 2) * 0.4 - 0.25, torch.rand(1, 7, 2) * 0.6 - 0.3
    pairwise = distance(a, b)
    assert pairwise.shape == (5, 7)
    loops = torch.tensor([[float(distance(a[i, 0], b[0, j])) for j in range(7)] for i in range(5)])
    torch.testing.assert_close(pairwise, loops)
    torch.testing.assert_close(pairwise, distance(b, a))


def test_grid_geodesic_of_a_goal_inside_the_inflated_wall_is_finite():
    distance = GridGeodesicDistance([-0.3, -0.35], [0.2, 0.35], WALL, spacing=0.025)
    inside = torch.tensor([-0.1, 0.0])
    assert bool(torch.isfinite(distance(inside, torch.tensor([-0.1, 0.3]))))


def test_grid_geodesic_layers_and_stencils():
    # One layer in z: a plane of 8 neighbours (stencil 1), 16 with stencil 2.
    box = torch.zeros(0, 2, 3)
    flat = GridGeodesicDistance([0.0, 0.0, 0.5], [0.2, 0.2, 0.5], box, spacing=0.1)
    assert flat.num_nodes == 9
    assert flat.num_edges == 2 * 3 * 2 + 2 * 2 * 2  # axis edges + diagonals
    cube = GridGeodesicDistance([0.0] * 3, [0.1] * 3, box, spacing=0.1)
    assert (cube.num_nodes, cube.num_edges) == (8, 28)  # 26 neighbours: a complete graph
    wide = GridGeodesicDistance([0.0, 0.0, 0.5], [0.2, 0.2, 0.5], box, spacing=0.1, stencil=2)
    assert wide.num_edges == flat.num_edges + 8  # the (1, 2) moves on a 3 x 3 grid


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"low": [0.0, 0.0], "high": [-1.0, 1.0]}, "high >= low"),
        ({"obstacles": torch.zeros(1, 2, 3)}, r"shape \[m, 2, 2\]"),
        ({"spacing": 0.0}, "spacing must be > 0"),
        ({"inflation": -0.1}, "inflation must be >= 0"),
        ({"stencil": 0}, "stencil must be an int >= 1"),
        ({"obstacles": torch.tensor([[[-1.0, -1.0], [1.0, 1.0]]])}, "every grid point"),
    ],
)
def test_grid_geodesic_rejects_bad_arguments(kwargs, message):
    arguments = {"low": [0.0, 0.0], "high": [0.5, 0.5], "obstacles": torch.zeros(0, 2, 2)}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        GridGeodesicDistance(
            arguments.pop("low"), arguments.pop("high"), arguments.pop("obstacles"), **arguments
        )
