import itertools
import math
import warnings

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_hgg.distances import GridGeodesicDistance, PolylineDistance, euclidean_distance
from torchrl_hgg.pool import TrajectoryPool
from torchrl_hgg.proposer import HGGGoalProposer

OBS, ACT = 4, 2
GAMMA, C, L, D_MAX = 0.9, 2.0, 4.0, 1.5


class ActorNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(OBS + 2, ACT)

    def forward(self, observation, goal):
        return torch.tanh(self.linear(torch.cat([observation, goal[..., :2]], dim=-1)))


class CriticNet(nn.Module):
    """Values on both sides of the clipping range [-1 / (1 - gamma), 0] = [-10, 0].

    Both stand-in networks ignore the tag coordinate of the goal.
    """

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(OBS + 2 + ACT, 1)
        self.calls = 0

    def forward(self, observation, goal, action):
        self.calls += 1
        return 8.0 * self.linear(torch.cat([observation, goal[..., :2], action], dim=-1)) - 4.0


def make_modules():
    torch.manual_seed(0)
    actor_net, critic_net = ActorNet(), CriticNet()
    actor = TensorDictModule(actor_net, ["observation", "desired_goal"], ["action"])
    critic = TensorDictModule(
        critic_net, ["observation", "desired_goal", "action"], ["state_action_value"]
    )
    return actor_net, critic_net, actor, critic


def tag_distance(a, b):
    """Euclidean on the first two goal coordinates: the third one carries a tag."""
    return euclidean_distance(a[..., :2], b[..., :2])


def tagged_trajectories(n, steps, seed=1):
    """Trajectories with random (x, y) and goal[..., 2] = 100 * trajectory + step."""
    gen = torch.Generator().manual_seed(seed)
    xy = torch.cumsum(0.3 * torch.randn(n, steps + 1, 2, generator=gen), dim=1)
    tag = 100.0 * torch.arange(n)[:, None] + torch.arange(steps + 1)[None]
    return torch.cat([xy, tag[..., None]], dim=-1), torch.randn(n, OBS, generator=gen)


def tagged_pool(n, steps, pool_size=1000, seed=1):
    ag, obs = tagged_trajectories(n, steps, seed)
    pool = TrajectoryPool(pool_size, threshold=0.0, distance=tag_distance)
    assert pool.extend(ag, initial_observation=obs).all()
    return pool


def loop_cost(actor_net, critic_net, pool, initial_goal, goal, distance, start_distance=None):
    """The cost of the paper, one target, trajectory and step at a time."""
    start_distance = start_distance or distance
    data = pool.trajectories()
    ag, obs = data["achieved_goals"], data["initial_observation"]
    l_star = L / ((1 - GAMMA) * D_MAX)
    cost = torch.empty(goal.shape[0], ag.shape[0])
    step = torch.empty(goal.shape[0], ag.shape[0], dtype=torch.long)
    with torch.no_grad():
        for i in range(goal.shape[0]):
            for j in range(ag.shape[0]):
                terms = []
                for t in range(ag.shape[1]):
                    action = actor_net(obs[j], ag[j, t])
                    value = float(critic_net(obs[j], ag[j, t], action))
                    value = min(max(value, -1.0 / (1.0 - GAMMA)), 0.0)
                    terms.append(float(distance(goal[i], ag[j, t])) - value / l_star)
                best = min(range(len(terms)), key=terms.__getitem__)
                start = C * float(start_distance(initial_goal[i], ag[j, 0]))
                cost[i, j], step[i, j] = start + terms[best], best
    return cost, step


def targets(k, seed=2):
    gen = torch.Generator().manual_seed(seed)
    initial = torch.cat([torch.randn(k, 2, generator=gen), torch.full((k, 1), -1.0)], -1)
    goal = torch.cat([torch.randn(k, 2, generator=gen), torch.full((k, 1), -1.0)], -1)
    return initial, goal


def make_proposer(pool, **kwargs):
    actor_net, critic_net, actor, critic = make_modules()
    kwargs = {"d_max": D_MAX, "gamma": GAMMA, "c": C, "L": L, "distance": tag_distance} | kwargs
    return actor_net, critic_net, HGGGoalProposer(actor, critic, pool, **kwargs)


def test_cost_matrix_equals_loop_and_matching_is_optimal():
    pool = tagged_pool(n=6, steps=4, pool_size=6)  # full: no padding, distinct trajectories
    actor_net, critic_net, proposer = make_proposer(pool)
    initial, goal = targets(4)
    proposed = proposer.propose(initial, goal)
    expected_cost, expected_step = loop_cost(
        actor_net, critic_net, pool, initial, goal, tag_distance
    )
    match = proposer.last_match
    torch.testing.assert_close(match["cost"], expected_cost, rtol=1e-5, atol=1e-5)
    # The matching is the optimum of the loop cost, over all injective assignments.
    best = min(
        itertools.permutations(range(6), 4),
        key=lambda p: sum(float(expected_cost[i, j]) for i, j in enumerate(p)),
    )
    assert match["trajectory"].tolist() == list(best)
    # The tags prove each goal is m(s_t) of the matched trajectory at its argmin step.
    chosen_step = expected_step[torch.arange(4), torch.tensor(best)]
    assert proposed[:, 2].tolist() == (100.0 * torch.tensor(best) + chosen_step).tolist()
    assert match["step"].tolist() == chosen_step.tolist()
    data = pool.trajectories()["achieved_goals"]
    torch.testing.assert_close(proposed, data[torch.tensor(best), chosen_step])


def test_value_term_and_clipping():
    pool = tagged_pool(n=5, steps=6)
    _, critic_net, proposer = make_proposer(pool)
    data = pool.trajectories()
    values = proposer.trajectory_values(data["achieved_goals"], data["initial_observation"])
    assert values.shape == (5, 7)
    assert values.max() <= 0 and values.min() >= -1.0 / (1 - GAMMA)
    # The stand-in critic reaches both clipping bounds on this data.
    assert (values == 0).any() and (values == -1.0 / (1 - GAMMA)).any()
    assert proposer.L_star == pytest.approx(L / ((1 - GAMMA) * D_MAX))


def test_values_are_clipped_to_the_returns_of_a_zero_one_reward():
    """With a {0, 1} reward the values lie in [0, 1 / (1 - gamma)] (issue #42): the {-1, 0}
    clip would set every value of a maze critic to 0 and HGG's value term would vanish."""
    pool = tagged_pool(n=5, steps=6)
    _, _, default = make_proposer(pool)
    _, _, proposer = make_proposer(pool, reward_range=(0.0, 1.0))
    data = pool.trajectories()
    values = proposer.trajectory_values(data["achieved_goals"], data["initial_observation"])
    raw = default.trajectory_values  # the same critic, clipped the other way
    assert values.min() >= 0 and values.max() <= 1.0 / (1 - GAMMA)
    assert (values == 0).any() and (values > 0).any()
    clipped = raw(data["achieved_goals"], data["initial_observation"])
    assert bool(((values > 0) & (clipped < 0)).sum() == 0)  # the two ranges meet only at 0


def test_one_batched_critic_call_per_proposal():
    pool = tagged_pool(n=7, steps=5)
    _, critic_net, proposer = make_proposer(pool)
    critic_net.calls = 0
    proposer.propose(*targets(3))
    assert critic_net.calls == 1


def test_no_value_term_without_critic_signal():
    # With V == 0 everywhere the cost is the plain distance cost of Eq. 9.
    pool = tagged_pool(n=5, steps=3)
    zero = TensorDictModule(
        lambda o, g, a: torch.zeros(*o.shape[:-1], 1),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    _, _, actor, _ = make_modules()
    proposer = HGGGoalProposer(actor, zero, pool, d_max=1.0, c=C, distance=tag_distance)
    initial, goal = targets(2)
    proposer.propose(initial, goal)
    ag = pool.trajectories()["achieved_goals"]
    expected = (
        C * tag_distance(initial[:, None], ag[None, :, 0])
        + tag_distance(goal[:, None, None], ag[None]).min(-1).values
    )
    torch.testing.assert_close(proposer.last_match["cost"], expected)


def test_empty_pool_returns_targets():
    pool = TrajectoryPool()
    _, critic_net, proposer = make_proposer(pool, goal_noise_std=0.5)
    initial, goal = targets(3)
    critic_net.calls = 0
    proposed = proposer.propose(initial, goal)
    assert torch.equal(proposed, goal) and proposed is not goal
    assert proposer.last_match is None and critic_net.calls == 0


def test_padding_with_a_small_pool():
    # Two trajectories, three targets: the pool is repeated cyclically.
    pool = tagged_pool(n=2, steps=3, pool_size=2)
    _, _, proposer = make_proposer(pool)
    proposed = proposer.propose(*targets(3))
    used = proposer.last_match["trajectory"].tolist()
    assert sorted(used) in ([0, 0, 1], [0, 1, 1])
    assert proposer.last_match["cost"].shape == (3, 2)
    assert proposed[:, 2].tolist() == [
        100.0 * j + t for j, t in zip(used, proposer.last_match["step"].tolist(), strict=True)
    ]
    # Padded to pool_size candidates (authors' rule): one trajectory can serve every target.
    ag, obs = tagged_trajectories(2, 3)
    ag[1, :, :2] += 100.0  # trajectory 1 is far from every target
    pool = TrajectoryPool(10, threshold=0.0, distance=tag_distance)
    pool.extend(ag, initial_observation=obs)
    _, _, proposer = make_proposer(pool)
    proposer.propose(*targets(3))
    assert proposer.last_match["trajectory"].tolist() == [0, 0, 0]
    # With only two copies of trajectory 0 (pool_size=2, padded to K=3), one target must take 1.
    pool = TrajectoryPool(2, threshold=0.0, distance=tag_distance)
    pool.extend(ag, initial_observation=obs)
    _, _, proposer = make_proposer(pool)
    proposer.propose(*targets(3))
    assert sorted(proposer.last_match["trajectory"].tolist()) == [0, 0, 1]


def test_noise_only_on_chosen_dims():
    pool = tagged_pool(n=3, steps=3, pool_size=10)
    gen = torch.Generator().manual_seed(0)
    _, _, proposer = make_proposer(pool, goal_noise_std=0.05, goal_noise_dims=(0, 1), generator=gen)
    proposed = proposer.propose(*targets(500))
    noise = proposed - proposer.last_match["goal"]
    assert torch.equal(noise[:, 2], torch.zeros(500))
    assert (noise[:, :2] != 0).all()
    assert noise[:, :2].std().item() == pytest.approx(0.05, rel=0.1)
    # Same generator seed, same noise.
    gen.manual_seed(0)
    again = proposer.propose(*targets(500))
    torch.testing.assert_close(again, proposed)
    _, _, proposer = make_proposer(pool, goal_noise_std=0.05, goal_noise_dims=(3,))
    with pytest.raises(ValueError, match="goal_noise_dims"):
        proposer.propose(*targets(2))


def test_output_dtype_and_device_follow_the_targets():
    pool = tagged_pool(n=4, steps=2)
    _, _, proposer = make_proposer(pool)
    initial, goal = targets(2)
    proposed = proposer.propose(initial.double(), goal.double())
    assert proposed.dtype == torch.float64


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"gamma": 1.0}, "gamma must lie in \\(0, 1\\), got 1.0"),
        ({"gamma": 0.0}, "gamma must lie in \\(0, 1\\), got 0.0"),
        ({"c": -0.5}, "c must be >= 0, got -0.5"),
        ({"L": 0.0}, "L must be > 0, got 0.0"),
        ({"d_max": -1.0}, "d_max must be a finite number > 0, got -1.0"),
        ({"d_max": math.inf}, "d_max must be a finite number > 0, got inf"),
        ({"goal_noise_std": -0.1}, "goal_noise_std must be >= 0, got -0.1"),
        (
            {"goal_noise_dims": (0, -1)},
            "goal_noise_dims must be non-negative ints, got \\(0, -1\\)",
        ),
        ({"distance": 3}, "distance must be callable, got 3"),
    ],
)
def test_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_proposer(TrajectoryPool(), **kwargs)


def test_bad_targets():
    _, _, proposer = make_proposer(tagged_pool(n=2, steps=2))
    with pytest.raises(ValueError, match="K >= 1"):
        proposer.propose(torch.zeros(0, 3), torch.zeros(0, 3))
    with pytest.raises(ValueError, match="must match"):
        proposer.propose(torch.zeros(2, 2), torch.zeros(2, 3))


def test_goal_dimension_must_match_the_pool():
    actor = TensorDictModule(lambda o, g: g, ["observation", "desired_goal"], ["action"])
    critic = TensorDictModule(
        lambda o, g, a: torch.zeros(*o.shape[:-1], 1),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    pool = TrajectoryPool()
    pool.extend(torch.rand(3, 5, 2), initial_observation=torch.rand(3, 2))
    proposer = HGGGoalProposer(actor, critic, pool, d_max=1.0)
    with pytest.raises(
        ValueError, match="targets' goals have 3 dimensions, the pool's trajectories 2"
    ):
        proposer.propose(torch.zeros(2, 3), torch.zeros(2, 3))


def test_noise_on_an_empty_pool_only_when_asked():
    initial, goal = targets(6)
    *_, quiet = make_proposer(TrajectoryPool(), goal_noise_std=0.05, goal_noise_dims=(0,))
    assert torch.equal(quiet.propose(initial, goal), goal)
    *_, noisy = make_proposer(
        TrajectoryPool(), goal_noise_std=0.05, goal_noise_dims=(0,), noise_on_empty_pool=True
    )
    proposed = noisy.propose(initial, goal)
    assert torch.equal(proposed[:, 1:], goal[:, 1:]) and not torch.equal(proposed, goal)


def test_warns_when_the_pool_is_never_fed():
    *_, proposer = make_proposer(TrajectoryPool(), warn_unfed_after=3)
    initial, goal = targets(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        proposer.propose(initial, goal)
        proposer.propose(initial, goal)
    with pytest.warns(UserWarning, match="never offered a trajectory"):
        proposer.propose(initial, goal)
    # A pool that was offered trajectories, none of which moved, is fed: no warning.
    fed = TrajectoryPool(threshold=10.0)
    fed.extend(torch.zeros(2, 3, goal.shape[-1]), initial_observation=torch.zeros(2, 4))
    assert len(fed) == 0 and fed.offered == 2
    *_, proposer = make_proposer(fed, warn_unfed_after=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        proposer.propose(initial, goal)


def test_state_dict_round_trip_with_weights_only(tmp_path):
    *_, proposer = make_proposer(
        tagged_pool(5, 4), goal_noise_std=0.1, generator=torch.Generator().manual_seed(3)
    )
    torch.save(proposer.state_dict(), tmp_path / "proposer.pt")
    *_, fresh = make_proposer(
        TrajectoryPool(), goal_noise_std=0.1, generator=torch.Generator().manual_seed(9)
    )
    fresh.load_state_dict(torch.load(tmp_path / "proposer.pt", weights_only=True))
    initial, goal = targets(3)
    assert torch.equal(fresh.propose(initial, goal), proposer.propose(initial, goal))


def test_goal_and_initial_state_distances_are_separate():
    pool = tagged_pool(n=5, steps=4, pool_size=5)
    actor_net, critic_net, proposer = make_proposer(pool, initial_state_distance=euclidean_distance)
    initial, goal = targets(3)
    proposer.propose(initial, goal)
    expected, _ = loop_cost(
        actor_net, critic_net, pool, initial, goal, tag_distance, euclidean_distance
    )
    torch.testing.assert_close(proposer.last_match["cost"], expected, rtol=1e-5, atol=1e-5)
    one_distance, _ = loop_cost(actor_net, critic_net, pool, initial, goal, tag_distance)
    assert not torch.allclose(expected, one_distance)  # the two placements differ here
    *_, same = make_proposer(pool)
    assert same.initial_state_distance is same.distance is tag_distance
    with pytest.raises(ValueError, match="initial_state_distance must be callable or None"):
        make_proposer(pool, initial_state_distance=3)


@pytest.mark.parametrize("metric", ["crafted", "graph"])
def test_obstacle_distances_send_goals_around_the_wall(metric):
    # A wall along x from -0.3 to 0 at y = 0; the object starts below it, the
    # target lies above. Trajectory 0 pushed straight up into the wall, trajectory
    # 1 went around its free end. With V = 0 only the distances decide.
    wall = torch.tensor([[[-0.3, -0.025], [0.0, 0.025]]])
    detour = torch.tensor([[-0.3, -0.15], [0.1, -0.15], [0.1, 0.15], [-0.3, 0.15]])
    obstacle_distance = {
        "crafted": PolylineDistance(detour),
        "graph": GridGeodesicDistance([-0.3, -0.35], [0.2, 0.35], wall, spacing=0.025, stencil=2),
    }[metric]
    start = torch.tensor([-0.1, -0.15])
    against_wall = torch.stack([start, torch.tensor([-0.1, -0.1]), torch.tensor([-0.1, -0.05])])
    around = torch.stack([start, torch.tensor([0.05, -0.1]), torch.tensor([0.08, 0.05])])
    pool = TrajectoryPool(2, threshold=0.0)
    pool.extend(torch.stack([against_wall, around]), initial_observation=torch.zeros(2, OBS))
    zero = TensorDictModule(
        lambda o, g, a: torch.zeros(*o.shape[:-1], 1),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    _, _, actor, _ = make_modules()
    target = torch.tensor([[-0.1, 0.15]])

    def proposal(distance):
        proposer = HGGGoalProposer(
            actor, zero, pool, d_max=1.0, distance=distance,
            initial_state_distance=euclidean_distance,
        )  # fmt: skip
        proposer.propose(start[None], target)
        return int(proposer.last_match["trajectory"]), int(proposer.last_match["step"])

    assert proposal(euclidean_distance) == (0, 2)  # straight-line nearest: against the wall
    assert proposal(obstacle_distance) == (1, 2)  # past the wall's end
