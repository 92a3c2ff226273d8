"""Where the critic's target is clipped: after the backup (the recipe) or before it.

The recipe clips the TD(0) target ``clip(r + gamma * Q', -1/(1-gamma), 0)`` as
the HER baselines do; the HGG authors' code clips the next value instead,
``r + gamma * clip(Q', -1/(1-gamma), 0)``. The two differ only where ``Q'`` is
positive or the backup leaves the range, e.g. a failed step (``r = -1``) whose
``Q' > 0``: the first bound lets its target reach 0, the second keeps it <= -1.

Reads recipe checkpoints (``RUN_DIR/checkpoint.pt``), draws training
minibatches with the run's own sampler (HER relabelling, energy prioritisation
when the run used it), evaluates ``Q'`` with the target networks, and reports
how many targets the two clips set apart and by how much. Prints a line per
checkpoint and merges the figures under ``target_clip`` into
benchmarks/results.json, keyed by run directory and episodes.

Run: .venv/bin/python benchmarks/target_clip.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
import yaml
from omegaconf import OmegaConf
from results_file import load_results, merge_results

from torchrl_hgg import make_env

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes import hgg  # noqa: E402
from recipes.factories import make_agent, make_buffer  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

BATCHES = 40


def compare_clips(run_dir: Path) -> dict:
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    cfg = OmegaConf.merge(OmegaConf.structured(hgg.Config), saved)
    _, loss, _, _ = make_agent(cfg, make_env(cfg.task, cfg.distribution, num_envs=1, seed=0))
    buffer, _ = make_buffer(cfg)
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    loss.load_state_dict(state["loss_module"])
    buffer.load_state_dict(state["buffer"])
    torch.manual_seed(0)
    batch = torch.cat([buffer.sample() for _ in range(BATCHES)])
    low, high = loss.return_bounds
    with torch.no_grad():
        following = batch["next"].clone()
        with loss.target_actor_network_params.to_module(loss.actor_network):
            loss.actor_network(following)
        with loss.target_value_network_params.to_module(loss.value_network):
            next_value = loss.value_network(following)["state_action_value"].squeeze(-1)
    reward = batch["next", "reward"].squeeze(-1)
    after = (reward + loss.gamma * next_value).clamp(low, high)
    before = reward + loss.gamma * next_value.clamp(low, high)
    gap = (after - before).abs()
    failed = reward < 0
    return {
        "episodes": int(state["cycle_index"]) * cfg.episodes,
        "transitions": len(batch),
        "next_value_positive": round(float((next_value > 0).double().mean()), 4),
        "targets_differ": round(float((gap > 1e-6).double().mean()), 4),
        "mean_abs_difference": round(float(gap.mean()), 4),
        "max_abs_difference": round(float(gap.max()), 4),
        "failed_steps_with_target_above_reward": round(
            float((after[failed] > reward[failed] + 1e-6).double().mean()), 4
        ),
        "mean_target": round(float(after.mean()), 3),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    section = load_results().get("target_clip", {})
    for run_dir in args.runs:
        if not (run_dir / "checkpoint.pt").exists():
            parser.error(f"no checkpoint.pt in {run_dir}")
        figures = compare_clips(run_dir)
        section[f"{run_dir} at {figures['episodes']} episodes"] = figures
        print(
            f"{run_dir} at {figures['episodes']} episodes: Q' > 0 on "
            f"{figures['next_value_positive']:.1%} of {figures['transitions']} transitions, "
            f"targets differ on {figures['targets_differ']:.1%} "
            f"(mean |diff| {figures['mean_abs_difference']:.4f}, "
            f"max {figures['max_abs_difference']:.3f}; mean target {figures['mean_target']:.2f})"
        )
    merge_results({"target_clip": section})


if __name__ == "__main__":
    main()
