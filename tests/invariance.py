"""Short recipe runs whose figures must not change unless learning is meant to change."""

from __future__ import annotations

import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))

import hgg  # noqa: E402

TIMING_COLUMNS = ("cycle_time_s", "time_s")
COMMON = [
    "task=FetchPush",
    "distribution=interval",
    "episodes=4",
    "eval_episodes=4",
    "epochs=1",
    "cycles=6",
    "warmup_steps=600",
    "updates_per_episode=3",
    "batch_size=32",
    "buffer_size=100",
    "hidden_size=32",
    "pool_size=20",
    "checkpoint_every=3",
    "progress_bar=false",
    "background_eval=false",
    "plots=false",
]
CONFIGS = {
    "hgg+ebp": [*COMMON, "method=hgg", "prioritization=energy"],
    "her": [*COMMON, "method=her", "prioritization=none"],
    # The authors' schedule and normaliser feed, as the schedule=episode runs use them.
    "hgg+ebp-episode": [
        *COMMON,
        "method=hgg",
        "prioritization=energy",
        "schedule=episode",
        "normalizer_next_observation=true",
        "goal_noise_empty_pool=true",
    ],
}


def run_config(overrides: list[str], out: Path) -> Path:
    with initialize_config_dir(config_dir=str(RECIPES / "config"), version_base=None):
        cfg = compose(config_name="hgg", overrides=[*overrides, f"out={out}"])
    return hgg.train(cfg)
