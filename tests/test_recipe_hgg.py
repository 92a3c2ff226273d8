"""The HGG / HER recipe end to end on tiny budgets: outputs, resume, bad config."""

import csv
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))

import hgg  # noqa: E402

TINY = [
    "task=FetchPush",
    "episodes=3",
    "eval_episodes=2",
    "epochs=1",
    "cycles=2",
    "warmup_steps=200",
    "updates_per_episode=2",
    "batch_size=16",
    "buffer_size=20",
    "hidden_size=16",
    "pool_size=10",
    "progress_bar=false",
]


def config(*overrides):
    with initialize_config_dir(config_dir=str(RECIPES / "config"), version_base=None):
        return compose(config_name="hgg", overrides=[*TINY, *overrides])


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("method,prioritization", [("hgg", "energy"), ("her", "none")])
def test_smoke_run_writes_everything(tmp_path, method, prioritization):
    out = hgg.train(
        config(f"method={method}", f"prioritization={prioritization}", f"out={tmp_path}")
    )
    progress = rows(out / "progress.csv")
    assert [int(r["cycle"]) for r in progress] == [0, 1]
    assert [int(r["episode"]) for r in progress] == [3, 6]
    assert int(progress[-1]["env_steps"]) == 6 * 50
    # Random actions and no update until the buffer holds warmup_steps=200 transitions.
    assert progress[0]["loss_value"] == "nan" and progress[1]["loss_value"] != "nan"
    for key in hgg.PROGRESS_FIELDS:
        float(progress[-1][key])
    assert 0.0 <= float(progress[-1]["test_success"]) <= 1.0
    assert len(rows(out / "proposals.csv")) == 6
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["method"] == method and saved["episodes"] == 3
    for name in ("checkpoint.pt", "success.png", "goals.png"):
        assert (out / name).stat().st_size > 0
    if method == "her":
        assert all(float(r["goal_distance"]) == 0.0 for r in progress)


def test_resume_continues_exactly(tmp_path):
    straight = hgg.train(
        config("cycles=4", "checkpoint_every=1", f"out={tmp_path / 'a'}", "plots=false")
    )
    hgg.train(config("cycles=2", "checkpoint_every=1", f"out={tmp_path / 'b'}", "plots=false"))
    resumed = hgg.train(
        config(
            "cycles=4", "checkpoint_every=1", f"out={tmp_path / 'b'}", "resume=true", "plots=false"
        )
    )
    a, b = rows(straight / "progress.csv"), rows(resumed / "progress.csv")
    assert [r["cycle"] for r in b] == ["0", "1", "2", "3"]
    for key in (
        "test_success",
        "train_success",
        "goal_distance",
        "loss_actor",
        "loss_value",
        "env_steps",
    ):
        assert [r[key] for r in a] == [r[key] for r in b], key
    assert len(rows(resumed / "proposals.csv")) == 4 * 3
    with pytest.raises(ValueError, match="episodes: 3 -> 4"):
        hgg.check_config(config("cycles=5", "episodes=4", f"out={resumed}", "resume=true"))


@pytest.mark.parametrize(
    "override,message",
    [
        ("task=FetchPsh", "Unknown task 'FetchPsh'"),
        ("method=hggg", "Unknown method 'hggg'; allowed: hgg, her"),
        ("prioritization=rank", "Unknown prioritization 'rank'"),
        ("distribution=obstacle", None),  # valid for FetchPush: no error expected here
        ("episodes=0", "episodes must be >= 1, got 0"),
        ("eval_episodes=0", "eval_episodes must be >= 1, got 0"),
        ("resume=true", "no checkpoint"),
    ],
)
def test_bad_config_stops_before_work(tmp_path, override, message):
    cfg = config(override, f"out={tmp_path / 'run'}")
    if message is None:
        hgg.check_config(cfg)
        return
    with pytest.raises(ValueError, match=message):
        hgg.train(cfg)
    assert not (tmp_path / "run").exists()


def test_unsupported_pair_and_energy_for_fingertips(tmp_path):
    with pytest.raises(ValueError, match="not defined for task 'FetchSlide'"):
        hgg.check_config(config("task=FetchSlide", "distribution=obstacle", f"out={tmp_path}"))
    with pytest.raises(ValueError, match="use prioritization=none"):
        hgg.check_config(config("task=HandReach", "prioritization=energy", f"out={tmp_path}"))
