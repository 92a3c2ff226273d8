"""The recipe on gymnasium goal-env ids it did not write (issue #42): facts read off the env."""

import csv
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir

from recipes import hgg
from recipes.factories import make_agent, make_envs, make_goal_proposal
from recipes.tasks import run_reward_fn, run_reward_range, run_task_spec, success_info_key
from torchrl_hgg.rewards import RewardRange

RECIPES = Path(__file__).resolve().parents[1] / "recipes"

# PointMaze episodes are 300 steps: a cycle of 2 episodes is 600 transitions.
TINY_MAZE = [
    "task=PointMaze_UMaze-v3",
    "episodes=2",
    "eval_episodes=2",
    "epochs=1",
    "cycles=2",
    "warmup_steps=300",
    "updates_per_episode=2",
    "batch_size=16",
    "buffer_size=10",
    "hidden_size=16",
    "pool_size=10",
    "prioritization=none",
    "progress_bar=false",
    "background_eval=false",
]


def config(*overrides):
    with initialize_config_dir(config_dir=str(RECIPES / "config"), version_base=None):
        cfg = compose(config_name="hgg", overrides=[*TINY_MAZE, *overrides])
    return cfg


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_the_maze_facts_come_from_the_env():
    cfg = config()
    hgg.check_config(cfg)
    spec = run_task_spec(cfg)
    assert cfg.distribution == "standard"
    assert spec.horizon == 300 and spec.goal_noise_dims == () and spec.height_index is None
    assert success_info_key(cfg) == "success"
    assert run_reward_range(cfg, run_reward_fn(cfg)) == RewardRange(0.0, 1.0)
    # Each fact can be overridden from the command line.
    cfg = config("reward_range=[-1,0]", "goal_noise_dims=[0,1]")
    hgg.check_config(cfg)
    assert run_reward_range(cfg, run_reward_fn(cfg)) == RewardRange(-1.0, 0.0)
    assert run_task_spec(cfg).goal_noise_dims == (0, 1)


def test_a_maze_run_clips_to_its_zero_one_returns(tmp_path):
    cfg = config(f"out={tmp_path}")
    hgg.check_config(cfg)
    train_env, eval_env = make_envs(cfg)
    nets, loss, _, _ = make_agent(cfg, train_env)
    proposal = make_goal_proposal(cfg, nets, train_env, eval_env)
    bounds = (0.0, 1.0 / (1.0 - cfg.gamma))
    assert loss.return_bounds == bounds
    assert proposal.proposer.reward_range.return_bounds(cfg.gamma) == bounds


def test_a_maze_run_trains_evaluates_checkpoints_plots_and_resumes(tmp_path):
    common = ("checkpoint_every=1", f"out={tmp_path / 'b'}")
    straight = hgg.train(config("cycles=3", "plots=false", f"out={tmp_path / 'a'}"))
    hgg.train(config("cycles=2", *common))
    resumed = hgg.train(config("cycles=3", *common, "resume=true"))
    a, b = rows(straight / "progress.csv"), rows(resumed / "progress.csv")
    assert [int(r["env_steps"]) for r in b] == [600, 1200, 1800]
    for key in ("test_success", "train_success", "goal_distance", "loss_value", "pool_size"):
        assert [r[key] for r in a] == [r[key] for r in b], key
    assert b[-1]["loss_value"] != "nan"
    saved = yaml.safe_load((resumed / "config.yaml").read_text())
    assert saved["task"] == "PointMaze_UMaze-v3" and saved["distribution"] == "standard"
    for name in ("checkpoint.pt", "success.png", "goals.png"):
        assert (resumed / name).stat().st_size > 0
    assert len(rows(resumed / "proposals.csv")) == 3 * 2


def test_env_kwargs_reach_the_env(tmp_path):
    cfg = config("+env_kwargs.max_episode_steps=40", f"out={tmp_path}")
    hgg.check_config(cfg)
    assert run_task_spec(cfg).horizon == 40
    train_env, _ = make_envs(cfg)
    assert train_env.rollout(100, break_when_any_done=True).shape[-1] == 40


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (
            ["task=PointMaze_UMaz-v3"],
            "Unknown task 'PointMaze_UMaz-v3': neither one of the paper's",
        ),
        (["distribution=interval"], "distribution='interval' cannot apply"),
        (["method=curriculum"], "method='curriculum' is not available for a gymnasium id"),
        (["distance=crafted"], "distance='crafted' is not available for a gymnasium id"),
        (["task=FetchReach-v4", "distance=graph"], "distance='graph' is not available"),
        (["horizon=100"], "horizon=100 but the env ends its episodes after 300 steps"),
        (["distance=graph"], "graph_spacing=0.025 puts 40,401 grid points on this maze"),
        (["goal_noise_dims=[2]"], "goal_noise_dims=[2] must index PointMaze_UMaze-v3's 2 goal"),
        (
            ["task=FetchPush", "+env_kwargs.reward_type=dense"],
            "env_kwargs={'reward_type': 'dense'}",
        ),
    ],
)
def test_what_the_recipe_cannot_run_is_one_line(tmp_path, capsys, arguments, message):
    with pytest.raises(SystemExit) as stop:
        hgg.main(config(*arguments, f"out={tmp_path / 'run'}"))
    assert stop.value.code == 2
    _, err = capsys.readouterr()
    assert "Traceback" not in err
    assert message in err
    assert not (tmp_path / "run").exists()


def test_the_paper_tasks_keep_their_clip_and_success(tmp_path):
    """The default run's numbers must not move: {-1, 0}, success at reward 0."""
    with initialize_config_dir(config_dir=str(RECIPES / "config"), version_base=None):
        cfg = compose(config_name="hgg", overrides=[f"out={tmp_path}"])
    hgg.check_config(cfg)
    assert cfg.distribution == "interval"
    assert run_reward_range(cfg, run_reward_fn(cfg)) == RewardRange(-1.0, 0.0)
    reward_fn = run_reward_fn(cfg)
    success = hgg.run_success_fn(reward_fn)
    goals = torch.zeros(2, 3)
    assert success(goals, goals + torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])).tolist() == [
        True,
        False,
    ]


def test_graph_distance_follows_the_maze_walls(tmp_path):
    """distance=graph on a maze: shortest paths on its free cells (issue #42's maze runs)."""
    from recipes.factories import make_goal_distances
    from torchrl_hgg.distances import GridGeodesicDistance

    cfg = config("distance=graph", "graph_spacing=0.25", f"out={tmp_path}")
    hgg.check_config(cfg)
    _, eval_env = make_envs(cfg)
    distances = make_goal_distances(cfg, eval_env)
    assert isinstance(distances.goal_term, GridGeodesicDistance)
    ends = torch.tensor([-1.0, 1.0]), torch.tensor([-1.0, -1.0])  # the U's two arms
    assert float(distances.goal_term(*ends)) > 4.0 > 2.0 == float(torch.dist(*ends))
    out = hgg.train(config("distance=graph", "graph_spacing=0.25", "cycles=1", f"out={tmp_path}"))
    assert len(rows(out / "progress.csv")) == 1


def test_a_maze_that_ends_episodes_on_success_trains(tmp_path):
    """continuing_task=False: episodes end early, padded in the buffer and the pool."""
    out = hgg.train(
        config("+env_kwargs.continuing_task=false", "goal_terminates=true", f"out={tmp_path}")
    )
    progress = rows(out / "progress.csv")
    assert len(progress) == 2 and progress[-1]["loss_value"] != "nan"
    assert int(progress[-1]["env_steps"]) <= 2 * 2 * 300
