"""How much of the training data the observation normaliser clips, by sampling scheme.

Reads a recipe checkpoint (``out/checkpoint.pt``), draws transitions from its
replay buffer uniformly and in proportion to the trajectory energies (EBP), and
reports, per observation dimension, the fraction that the normaliser's clip
(+-5 standard deviations) saturates. A dimension clipped often is one the
networks cannot read on exactly those transitions.

Prints a table and merges it under ``normalizer_clipping`` into
benchmarks/results.json, keyed by the checkpoint's run directory.

Run: .venv/bin/python benchmarks/normalizer_clipping.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from results_file import load_results, merge_results

# Observation layout of the Fetch tasks (gymnasium-robotics).
FETCH_OBSERVATION = (
    ["grip_x", "grip_y", "grip_z"]
    + ["object_x", "object_y", "object_z"]
    + ["rel_x", "rel_y", "rel_z"]
    + ["finger_l", "finger_r"]
    + ["rot_x", "rot_y", "rot_z"]
    + ["velp_x", "velp_y", "velp_z"]
    + ["velr_x", "velr_y", "velr_z"]
    + ["grip_velp_x", "grip_velp_y", "grip_velp_z"]
    + ["finger_vel_l", "finger_vel_r"]
)
SAMPLES, CLIP = 20_000, 5.0


def clipped_fractions(run_dir: Path, generator: torch.Generator) -> dict:
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    normalizer = state["loss_module"]

    def buffer_of(suffix):
        return next(v for k, v in normalizer.items() if k.endswith(suffix)).double()

    mean, std = buffer_of("obs_normalizer.mean"), buffer_of("obs_normalizer.std")
    storage = state["buffer"]["_storage"]["_storage"]
    observation = storage["observation"].double()
    next_ag, ag = storage["next.achieved_goal"].double(), storage["achieved_goal"].double()
    stored = int(state["buffer"]["_storage"]["_len"])  # rows past it were never written
    observation, ag, next_ag = observation[:stored], ag[:stored], next_ag[:stored]
    energy = state["buffer"]["_sampler"]["energy"]
    weights = {"uniform": torch.ones(stored, dtype=torch.float64)}
    if energy is not None and float(energy[:stored].sum()) > 0:
        weights["energy"] = energy[:stored].double()
    horizon = observation.shape[1]
    moved = (next_ag[:, -1] - ag[:, 0]).norm(dim=-1) > 0.01
    out = {"episodes": stored, "moved_over_1cm": round(float(moved.double().mean()), 4)}
    names = FETCH_OBSERVATION if observation.shape[-1] == len(FETCH_OBSERVATION) else None
    for scheme, w in weights.items():
        rows = torch.multinomial(w, SAMPLES, replacement=True, generator=generator)
        steps = torch.randint(horizon, (SAMPLES,), generator=generator)
        normalised = (observation[rows, steps] - mean) / std
        fraction = (normalised.abs() > CLIP).double().mean(0).tolist()
        labels = names or [f"dim_{i}" for i in range(len(fraction))]
        out[scheme] = {label: round(f, 4) for label, f in zip(labels, fraction, strict=True)}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    generator = torch.Generator().manual_seed(0)
    section = load_results().get("normalizer_clipping", {})
    for run_dir in args.runs:
        figures = clipped_fractions(run_dir, generator)
        section[str(run_dir)] = figures
        print(
            f"{run_dir}: {figures['episodes']} episodes, {figures['moved_over_1cm']:.1%} moved the object"
        )
        schemes = [s for s in ("uniform", "energy") if s in figures]
        print("  dimension      " + "  ".join(f"{s:>8s}" for s in schemes))
        for label in figures["uniform"]:
            values = [figures[s][label] for s in schemes]
            if max(values) >= 0.01:
                print(f"  {label:14s} " + "  ".join(f"{v:8.1%}" for v in values))
    merge_results({"normalizer_clipping": section})


if __name__ == "__main__":
    main()
