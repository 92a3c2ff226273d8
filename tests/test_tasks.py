"""Task distributions of appendix B.1, B.3, D.2 and 5.2, checked over seeded resets."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium_robotics.utils import rotations
from scipy import stats
from torchrl.envs.utils import check_env_specs, step_mdp

import torchrl_hgg
from torchrl_hgg import DISTRIBUTIONS, TASKS, env_id, make_env
from torchrl_hgg.envs.hand import z_rotation
from torchrl_hgg.envs.tasks import TASK_SPECS, GoalKind, task_spec

RESETS = 300


def resets(name, n=RESETS):
    env = gym.make(name)
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        yield env.unwrapped, obs


def segment_parameters(points, start, end):
    """Position of each point along the segment (0..1) and its distance from it."""
    start, end = np.asarray(start), np.asarray(end)
    direction = end - start
    u = (points - start) @ direction / (direction @ direction)
    off = np.linalg.norm(points - (start + u[:, None] * direction), axis=-1)
    return u, off


def assert_uniform_on_segment(points, start, end):
    u, off = segment_parameters(points, start, end)
    assert off.max() < 1e-3
    assert u.min() > -1e-3 and u.max() < 1 + 1e-3
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    assert u.min() < 0.05 and u.max() > 0.95  # covers both ends


FETCH_SEGMENTS = [
    # (task, distribution, object segment or None, goal segment, origin)
    (
        "FetchPush",
        "interval",
        ((-0.15, -0.15, 0), (0.15, -0.15, 0)),
        ((-0.15, 0.15, 0), (0.15, 0.15, 0)),
    ),
    (
        "FetchPickAndPlace",
        "interval",
        ((-0.15, -0.15, 0), (0.15, -0.15, 0)),
        ((-0.15, 0.15, 0.45), (0.15, 0.15, 0.45)),
    ),
    (
        "FetchSlide",
        "interval",
        ((-0.05, -0.1, 0), (-0.05, 0.1, 0)),
        ((0.55, -0.15, 0), (0.55, 0.15, 0)),
    ),
    (
        "FetchPush",
        "obstacle",
        ((-0.15, -0.15, 0), (-0.045, -0.15, 0)),
        ((-0.15, 0.15, 0), (-0.045, 0.15, 0)),
    ),
]


@pytest.mark.parametrize("task,distribution,object_segment,goal_segment", FETCH_SEGMENTS)
def test_fetch_object_and_goal_on_segments(task, distribution, object_segment, goal_segment):
    objects, goals = [], []
    for env, obs in resets(env_id(task, distribution)):
        origin = np.array([*env.origin_gripper_xpos[:2], env.height_offset])
        objects.append(obs["achieved_goal"] - origin)
        goals.append(obs["desired_goal"] - origin)
    assert_uniform_on_segment(np.array(objects), *object_segment)
    assert_uniform_on_segment(np.array(goals), *goal_segment)


def test_origin_is_gripper_projection_on_table():
    env = gym.make(env_id("FetchPush")).unwrapped
    env.reset(seed=0)
    np.testing.assert_allclose(env.table_origin[:2], [1.363, 0.749], atol=2e-3)
    assert env.table_surface == pytest.approx(0.40, abs=1e-3)


def test_fetch_reach_goal_relative_to_gripper():
    goals = [
        obs["desired_goal"] - env.origin_gripper_xpos
        for env, obs in resets(env_id("FetchReach", "interval"))
    ]
    assert_uniform_on_segment(np.array(goals), (-0.15, 0.15, 0.15), (0.15, 0.15, 0.15))


@pytest.mark.parametrize("task", ["FetchPush", "FetchPickAndPlace"])
def test_curriculum_fixed_object_goal_in_square(task):
    objects, goals = [], []
    for env, obs in resets(env_id(task, "curriculum"), n=200):
        objects.append(obs["achieved_goal"] - env.table_origin)
        goals.append(obs["desired_goal"] - env.table_origin)
    objects, goals = np.array(objects), np.array(goals)
    np.testing.assert_allclose(objects, np.tile([-0.15, -0.15, 0.0], (len(objects), 1)), atol=1e-6)
    assert np.abs(goals[:, :2]).max() <= 0.15 + 1e-9
    assert np.abs(goals[:, :2]).max() > 0.14
    if task == "FetchPush":
        np.testing.assert_allclose(goals[:, 2], 0.0, atol=1e-9)
    else:
        assert goals[:, 2].min() >= -1e-9 and goals[:, 2].max() <= 0.45 + 1e-9
        assert 0.3 < np.mean(goals[:, 2] > 1e-9) < 0.7


def test_standard_is_the_simulators_distribution():
    ours = gym.make(env_id("FetchPush", "standard"))
    theirs = gym.make("FetchPush-v4")
    for seed in range(20):
        a, _ = ours.reset(seed=seed)
        b, _ = theirs.reset(seed=seed)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def relative_z_angle(quat, reference):
    """Angle of the rotation taking ``reference`` to ``quat`` about the body z axis."""
    rel = rotations.quat_mul(rotations.quat_conjugate(reference), quat)
    rel = rel * np.sign(rel[..., :1])
    assert np.abs(rel[..., 1:3]).max() < 1e-6, "rotation is not about z"
    return 2 * np.arctan2(rel[..., 3], rel[..., 0])


@pytest.mark.parametrize("task", ["HandManipulateBlockRotate", "HandManipulateEggRotate"])
def test_hand_rotations_in_intervals(task):
    goal_angles, initial_angles = [], []
    for env, obs in resets(env_id(task, "interval"), n=150):
        default = env._default_quat()
        assert obs["desired_goal"].shape == (4,) and obs["achieved_goal"].shape == (4,)
        goal_angles.append(relative_z_angle(obs["desired_goal"], default) % (2 * np.pi))
        # The pose settles for a few steps after the initial rotation, so compare
        # the achieved orientation's yaw loosely.
        yaw = rotations.quat2euler(
            rotations.quat_mul(rotations.quat_conjugate(default), obs["achieved_goal"])
        )[2]
        initial_angles.append(yaw)
    goal_angles, initial_angles = np.array(goal_angles), np.array(initial_angles)
    low, high = np.pi - np.pi / 4, np.pi + np.pi / 4
    assert goal_angles.min() >= low - 1e-6 and goal_angles.max() <= high + 1e-6
    assert stats.kstest((goal_angles - low) / (high - low), "uniform").pvalue > 1e-3
    assert np.abs(initial_angles).max() < np.pi / 4 + 0.15
    assert np.abs(initial_angles).max() > np.pi / 4 - 0.15


def test_hand_rotate_reward_is_rotation_criterion_on_quaternions():
    env = gym.make(env_id("HandManipulateBlockRotate")).unwrapped
    env.reset(seed=0)
    goal = z_rotation(0.0)
    near = np.stack([z_rotation(0.05), z_rotation(0.2), z_rotation(-0.09)])
    reward = env.compute_reward(near, np.tile(goal, (3, 1)), None)
    np.testing.assert_array_equal(reward, [0.0, -1.0, 0.0])


def test_pen_batched_reward_matches_single():
    env = gym.make(env_id("HandManipulatePenRotate")).unwrapped
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 4))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = rng.normal(size=(6, 4))
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    # Same orientation up to a z turn, which the pen task ignores.
    b[:3] = [rotations.quat_mul(z_rotation(0.5), q) for q in a[:3]]
    batched = env.compute_reward(a, b, None)
    single = [env.compute_reward(a[i], b[i], None) for i in range(6)]
    np.testing.assert_array_equal(batched, single)
    assert -1.0 in batched


def test_hand_reach_meeting_point_shifted_along_one_axis():
    axes = []
    for env, obs in resets(env_id("HandReach", "interval"), n=200):
        shift = env.meeting_point - env.default_meeting_point
        moved = np.flatnonzero(np.abs(shift) > 1e-12)
        assert len(moved) == 1
        assert shift[moved[0]] == pytest.approx(0.005, abs=1e-12)
        axes.append(moved[0])
        tips = obs["desired_goal"].reshape(5, 3)
        at_rest = np.allclose(tips, env.initial_goal.reshape(5, 3))
        near_meeting = np.linalg.norm(tips - env.meeting_point, axis=-1)
        assert at_rest or np.sum(np.isclose(near_meeting, 0.005)) == 2
    counts = np.bincount(axes, minlength=3)
    assert stats.chisquare(counts).pvalue > 1e-3


def test_every_pair_registered_and_makeable():
    for task, distribution in TASK_SPECS:
        name = env_id(task, distribution)
        assert name == f"torchrl_hgg/{task}-{distribution}-v0"
        assert name in gym.registry
    assert {t for t, _ in TASK_SPECS} == set(TASKS)
    assert {d for _, d in TASK_SPECS} == set(DISTRIBUTIONS)


@pytest.mark.parametrize(
    "args,message",
    [
        (("FetchPsh",), "Unknown task 'FetchPsh'; allowed: FetchPush"),
        (("FetchPush", "hard"), "Unknown distribution 'hard'; allowed: interval, standard"),
        (("FetchSlide", "obstacle"), "not defined for task 'FetchSlide'; it exists for: FetchPush"),
        (("HandReach", "curriculum"), "it exists for: FetchPush, FetchPickAndPlace"),
    ],
)
def test_bad_names_raise(args, message):
    with pytest.raises(ValueError, match=message):
        make_env(*args)


def test_bad_num_envs_raises():
    with pytest.raises(ValueError, match="num_envs must be a positive integer, got 0"):
        make_env("FetchPush", num_envs=0)


@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("task", ["FetchPush", "HandManipulateEggRotate"])
def test_torchrl_env_specs_and_keys(task, num_envs):
    env = make_env(task, num_envs=num_envs, seed=0)
    check_env_specs(env)
    td = env.reset()
    batch = (num_envs,) if num_envs > 1 else ()
    assert td.batch_size == torch.Size(batch)
    for key in ("observation", "achieved_goal", "desired_goal"):
        assert td[key].dtype == torch.float32
    assert "is_success" in env.observation_spec.keys()


def test_seeded_resets_reproducible():
    a = make_env("FetchPush", num_envs=2, seed=7).reset()
    b = make_env("FetchPush", num_envs=2, seed=7).reset()
    torch.testing.assert_close(a["desired_goal"], b["desired_goal"])
    c = make_env("FetchPush", num_envs=2, seed=8).reset()
    assert not torch.allclose(a["desired_goal"], c["desired_goal"])


def test_batched_terminal_observations_are_real():
    """Each batched copy runs exactly as a lone env with the same seed, last step included."""
    torch.manual_seed(0)
    actions = torch.rand(3, 50, 4) * 2 - 1
    batched = make_env("FetchPush", num_envs=3, seed=10)
    td = batched.reset()
    steps = []
    for t in range(50):
        td["action"] = actions[:, t]
        td = batched.step(td)
        steps.append(td["next"].clone())
        td = step_mdp(td)
    last = steps[-1]
    assert last["truncated"].all()
    for i in range(3):
        single = gym.make(env_id("FetchPush"))
        # TorchRL's set_seed resets once with the seed; the test's reset is the next one.
        single.reset(seed=10 + i)
        single.reset()
        for t in range(50):
            obs, *_ = single.step(actions[i, t].numpy())
        np.testing.assert_allclose(
            last["achieved_goal"][i].numpy(), obs["achieved_goal"], atol=1e-5
        )
        np.testing.assert_allclose(last["observation"][i].numpy(), obs["observation"], atol=1e-5)
        assert np.abs(obs["observation"]).sum() > 0


def test_package_exports():
    assert torchrl_hgg.make_env is make_env


def test_task_specs_agree_with_the_envs():
    goal_sizes = {GoalKind.POSITION: 3, GoalKind.QUATERNION: 4, GoalKind.FINGERTIPS: 15}
    checked = set()
    for (task, distribution), spec in TASK_SPECS.items():
        assert (spec.task, spec.distribution) == (task, distribution)
        assert gym.spec(spec.env_id).max_episode_steps == spec.horizon
        assert spec.energy_clip is None or spec.goal_kind is not GoalKind.FINGERTIPS
        if task not in checked:
            env = gym.make(spec.env_id)
            assert env.observation_space["desired_goal"].shape == (goal_sizes[spec.goal_kind],)
            assert all(d < goal_sizes[spec.goal_kind] for d in spec.goal_noise_dims)
            env.close()
            checked.add(task)
    assert checked == set(TASKS)
    assert task_spec("HandReach").energy_clip is None
    assert task_spec("FetchSlide", "standard").goal_noise_dims == (0, 1)
    assert task_spec("HandManipulatePenRotate").goal_noise_dims == ()
