"""Train DDPG with Hindsight Goal Generation (HGG) or plain HER on a paper task.

Ren et al., "Exploration via Hindsight Goal Generation", NeurIPS 2019. Every
cycle resets K envs on the target distribution, lets HGG pick one exploration
goal per env (a min-cost matching between targets and past trajectories,
scored by the critic) or keeps the targets (HER), rolls out the K episodes
(in one batch, or in batches of ``rollout_batch`` each followed by its
updates), stores them, runs 20 DDPG+HER minibatch updates per episode, and
evaluates the deterministic policy on the target distribution.

    python recipes/hgg.py                              # HGG+EBP on FetchPush-interval
    python recipes/hgg.py method=her prioritization=none seed=3 epochs=2
    python recipes/hgg.py out=runs/a resume=true       # continue a killed run

Writes to ``out``: ``config.yaml``, ``progress.csv`` (one row per cycle),
``proposals.csv`` (exploration and target goals of every episode), TorchRL CSV
logger scalars under ``logs/``, ``checkpoint.pt`` every ``checkpoint_every``
cycles, and the plots ``success.png`` and ``goals.png``.
"""

from __future__ import annotations

import csv
import os
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import hydra
import numpy as np
import torch
import yaml
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.record.loggers.csv import CSVLogger
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))

from evaluation import Evaluator  # noqa: E402
from factories import (  # noqa: E402
    env_rng_states,
    episode_length,
    eval_seed,
    make_agent,
    make_buffer,
    make_envs,
    make_goal_proposal,
    seed_everything,
    set_env_rng_states,
)
from plot import plot_curves, plot_goals  # noqa: E402

from torchrl_hgg import DISTRIBUTIONS, TASKS, UpdateImplementation, env_id  # noqa: E402
from torchrl_hgg.cycle import NormalizerData, Schedule, TrainingCycle  # noqa: E402
from torchrl_hgg.envs.tasks import task_spec  # noqa: E402

METHODS = ("hgg", "her")
PRIORITIZATIONS = ("none", "energy")
HER_STRATEGIES = ("future", "final")


@dataclass
class Config:
    # Task and method
    task: str = "FetchPush"
    distribution: str = "interval"
    method: str = "hgg"  # hgg | her
    prioritization: str = "energy"  # none | energy (the authors' default)
    seed: int = 0
    # Protocol (appendix C.1; DESIGN.md): epochs x cycles x K episodes
    epochs: int = 20
    cycles: int = 20
    episodes: int = 50  # per cycle (K)
    # Episodes rolled out together (None: all K). A cycle runs K / rollout_batch
    # rollouts, each with one matching of its targets and followed by its
    # 20 x rollout_batch updates; the authors' code trains after every episode.
    rollout_batch: Optional[int] = None  # noqa: UP045 (OmegaConf reads typing.Optional)
    # When a cycle trains (torchrl_hgg.cycle.Schedule): cycle = the K episodes
    # (or each rollout_batch) rolled out together, then their updates; episode =
    # the authors' code: all K envs reset together (one matching of K targets),
    # then the episodes one after another, each followed by its updates.
    schedule: str = "cycle"
    eval_episodes: int = 100
    warmup_steps: int = 10_000  # env steps of random actions before the first update
    # DDPG + HER
    buffer_size: int = 10_000  # trajectories
    batch_size: int = 256
    updates_per_episode: int = 20
    her_ratio: float = 0.8
    her_strategy: str = "future"
    gamma: float = 0.98
    polyak: float = 0.95
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    action_l2: float = 1.0
    random_eps: float = 0.3
    noise_eps: float = 0.2
    hidden_size: int = 256
    hidden_layers: int = 3
    # What feeds the observation and goal normalisers: one minibatch per episode
    # drawn like the training batches, prioritisation included (sampled, the HGG
    # authors' code), or every new transition with HER-relabelled goals (rollout,
    # the HER baselines). With EBP, rollout statistics miss the moving-object data
    # the networks train on and clip it (results/README.md): EBP then fails.
    normalizer_data: str = "sampled"
    # Feed the observation normaliser o_{t+1} beside o_t (the authors' code).
    normalizer_next_observation: bool = False
    update_implementation: str = "fused"  # fused | loss_module (same updates, fused is faster)
    # HGG
    hgg_c: float = 3.0
    hgg_L: float = 5.0
    pool_size: int = 1000
    pool_threshold: float = 0.01
    goal_noise: float = 0.05  # on x, y of position goals only (appendix C.2)
    # Add that noise to the targets while the pool is empty (the authors' code).
    goal_noise_empty_pool: bool = False
    # Run
    out: str = "runs/${task}-${distribution}-${method}-${prioritization}-s${seed}"
    checkpoint_every: int = 5  # cycles
    resume: bool = False
    threads: int = 1
    # Run each cycle's test episodes in a worker process while the next cycle
    # trains (same figures; uses a second core, off when runs share the cores).
    background_eval: bool = True
    progress_bar: bool = True
    plots: bool = True


ConfigStore.instance().store(name="hgg_config", node=Config)


def check_config(cfg: Config) -> None:
    """Stop before any work on values the run cannot use."""

    def choice(name, allowed):
        value = getattr(cfg, name)
        if value not in allowed:
            raise ValueError(f"Unknown {name} {value!r}; allowed: {', '.join(allowed)}.")

    choice("task", TASKS)
    choice("distribution", DISTRIBUTIONS)
    env_id(cfg.task, cfg.distribution)  # raises for pairs the paper does not define
    choice("method", METHODS)
    choice("prioritization", PRIORITIZATIONS)
    choice("her_strategy", HER_STRATEGIES)
    choice("normalizer_data", [m.value for m in NormalizerData])
    choice("schedule", [m.value for m in Schedule])
    choice("update_implementation", [m.value for m in UpdateImplementation])
    if cfg.rollout_batch is None:
        cfg.rollout_batch = cfg.episodes
    if cfg.schedule == "episode" and cfg.rollout_batch != cfg.episodes:
        raise ValueError(
            f"schedule=episode rolls out the K={cfg.episodes} episodes one by one after one "
            f"reset of all K; rollout_batch={cfg.rollout_batch} applies to schedule=cycle only."
        )
    for name in (
        "epochs",
        "cycles",
        "episodes",
        "rollout_batch",
        "eval_episodes",
        "batch_size",
        "buffer_size",
        "updates_per_episode",
        "pool_size",
        "checkpoint_every",
        "threads",
        "hidden_size",
        "hidden_layers",
    ):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)}.")
    if cfg.episodes % cfg.rollout_batch:
        raise ValueError(
            f"rollout_batch must divide episodes; got rollout_batch={cfg.rollout_batch}, "
            f"episodes={cfg.episodes}."
        )
    if cfg.warmup_steps < 0:
        raise ValueError(f"warmup_steps must be >= 0, got {cfg.warmup_steps}.")
    spec = task_spec(cfg.task, cfg.distribution)
    if cfg.prioritization == "energy" and spec.energy_clip is None:
        raise ValueError(
            f"prioritization='energy' needs position or quaternion goals; {cfg.task} has "
            f"{spec.goal_kind.value} goals: use prioritization=none."
        )
    if cfg.resume:
        if not (Path(cfg.out) / "checkpoint.pt").exists():
            raise ValueError(f"resume=true but there is no checkpoint in {cfg.out!r}.")
        saved = yaml.safe_load((Path(cfg.out) / "config.yaml").read_text())
        # Runs saved before these keys existed rolled out all K at once, fed by rollouts.
        ran_with = {
            "rollout_batch": saved.get("episodes"),
            "normalizer_data": "rollout",
            "schedule": "cycle",
            "normalizer_next_observation": False,
            "goal_noise_empty_pool": False,
            **saved,
        }
        changed = [
            f"{key}: {ran_with[key]!r} -> {getattr(cfg, key)!r}"
            for key in RESUME_FIXED
            if key in ran_with and ran_with[key] != getattr(cfg, key)
        ]
        if changed:
            raise ValueError(
                "resume=true continues the run in place; these settings differ from the "
                f"checkpoint's: {'; '.join(changed)}."
            )


# What a resumed run must share with its checkpoint (the budget and I/O may change).
RESUME_FIXED = (
    "task",
    "distribution",
    "method",
    "prioritization",
    "seed",
    "episodes",
    "rollout_batch",
    "schedule",
    "normalizer_data",
    "normalizer_next_observation",
    "goal_noise_empty_pool",
    "eval_episodes",
    "buffer_size",
    "hidden_size",
    "hidden_layers",
    "pool_size",
)

PROGRESS_FIELDS = [
    "epoch",
    "cycle",
    "episode",
    "env_steps",
    "test_success",
    "test_goal_distance",
    "train_success",
    "goal_distance",
    "loss_actor",
    "loss_value",
    "pool_size",
    "cycle_time_s",
    "time_s",
]


def append_rows(path: Path, fields: list[str], rows: list[dict]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        if new:
            writer.writeheader()
        writer.writerows(rows)


def truncate_csv(path: Path, keep) -> None:
    """Drop rows written after the checkpoint a resumed run restarts from."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        fields, rows = reader.fieldnames, [row for row in reader if keep(row)]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def save_checkpoint(path: Path, state: dict) -> None:
    # Write then rename: a run killed mid-write keeps its previous checkpoint.
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def train(cfg: Config) -> Path:
    check_config(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(OmegaConf.to_container(cfg, resolve=True)))
    torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)

    # Envs, agent, replay, goal proposal
    train_env, eval_env = make_envs(cfg)
    horizon = episode_length(cfg)
    nets, loss_module, updater, exploration = make_agent(cfg, train_env)
    buffer, sampler = make_buffer(cfg)
    pool = proposer = transform = None
    if cfg.method == "hgg":
        pool, proposer, transform = make_goal_proposal(cfg, nets, train_env, eval_env)
    training = TrainingCycle(
        train_env,
        TensorDictSequential(nets.actor, exploration),
        buffer,
        updater,
        episodes=cfg.episodes,
        horizon=horizon,
        updates_per_episode=cfg.updates_per_episode,
        warmup_steps=cfg.warmup_steps,
        schedule=cfg.schedule,
        normalizer_data=cfg.normalizer_data,
        normalize_next_observation=cfg.normalizer_next_observation,
        pool=pool,
    )
    evaluator = Evaluator(
        eval_env,
        nets.actor,
        horizon,
        env_spec=dict(
            task=cfg.task,
            distribution=cfg.distribution,
            num_envs=cfg.eval_episodes,
            seed=eval_seed(cfg),
            hidden_sizes=(cfg.hidden_size,) * cfg.hidden_layers,
        ),
        background=cfg.background_eval,
        threads=cfg.threads,
    )
    logger = CSVLogger(exp_name="logs", log_dir=str(out))

    def checkpoint_state(cycle_index: int, env_steps: int, elapsed: float) -> dict:
        return {
            "cycle_index": cycle_index,
            "env_steps": env_steps,
            "elapsed": elapsed,
            "loss_module": loss_module.state_dict(),
            **updater.state_dict(),
            "buffer": buffer.state_dict(),
            "transform": transform.state_dict() if transform is not None else None,
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": np.random.get_state(),
                "python": random.getstate(),
                "train_env": env_rng_states(train_env),
                "eval_env": evaluator.rng_states(),
            },
        }

    start_cycle, env_steps, elapsed = 0, 0, 0.0
    if cfg.resume:
        state = torch.load(out / "checkpoint.pt", weights_only=False)
        loss_module.load_state_dict(state["loss_module"])
        updater.load_state_dict(state)
        buffer.load_state_dict(state["buffer"])
        if transform is not None:
            transform.load_state_dict(state["transform"])
        torch.set_rng_state(state["rng"]["torch"])
        np.random.set_state(state["rng"]["numpy"])
        random.setstate(state["rng"]["python"])
        set_env_rng_states(train_env, state["rng"]["train_env"])
        evaluator.set_rng_states(state["rng"]["eval_env"])
        start_cycle, env_steps, elapsed = state["cycle_index"], state["env_steps"], state["elapsed"]
        for name in ("progress.csv", "proposals.csv"):
            truncate_csv(out / name, lambda row: int(row["cycle"]) < start_cycle)
    else:
        for name in ("progress.csv", "proposals.csv"):
            (out / name).unlink(missing_ok=True)

    total_cycles = cfg.epochs * cfg.cycles
    bar = tqdm(
        range(start_cycle, total_cycles),
        initial=start_cycle,
        total=total_cycles,
        disable=not cfg.progress_bar,
        desc=f"{cfg.method}{'+EBP' if cfg.prioritization == 'energy' else ''} {cfg.task}",
    )

    def complete(row: dict) -> dict:
        row["test_success"], row["test_goal_distance"] = evaluator.result()
        return row

    def write_progress(row: dict) -> None:
        append_rows(out / "progress.csv", PROGRESS_FIELDS, [row])
        for key in ("test_success", "train_success", "goal_distance", "loss_actor", "loss_value"):
            logger.log_scalar(key, row[key], step=row["episode"])
        bar.set_postfix(
            success=f"{row['test_success']:.2f}", goal_dist=f"{row['goal_distance']:.3f}"
        )

    # The worker (background_eval) must not outlive a run that fails.
    try:
        pending = None  # a row whose test episodes are still running in the worker
        for cycle_index in bar:
            cycle_start = time.perf_counter()
            epoch, cycle = divmod(cycle_index, cfg.cycles)
            result = training.run()
            rollout = result["episodes"]
            env_steps += rollout.numel()

            # Log the exploration now; the test figures once the evaluation is in.
            first = rollout[:, 0]
            targets = first.get("target_goal", first["desired_goal"])
            goals = first["desired_goal"]
            row = {
                "epoch": epoch,
                "cycle": cycle_index,
                "episode": (cycle_index + 1) * cfg.episodes,
                "env_steps": env_steps,
                # Success on the targets, whatever goal the episode explored toward.
                "train_success": _target_success(rollout, targets, sampler.reward_fn),
                "goal_distance": (goals - targets).norm(dim=-1).mean().item(),
                "loss_actor": result["loss_actor"].item(),
                "loss_value": result["loss_value"].item(),
                "pool_size": len(pool) if pool is not None else 0,
            }
            write_proposals(out / "proposals.csv", cycle_index, goals, targets)

            # Evaluate: in place, or in the worker while the next cycle trains. A
            # checkpoint waits for its cycle's evaluation, so it holds every row.
            if pending is not None:
                write_progress(complete(pending))
            evaluator.submit()
            checkpoint_now = (cycle_index + 1) % cfg.checkpoint_every == 0 or (
                cycle_index + 1 == total_cycles
            )
            if checkpoint_now or not cfg.background_eval:
                complete(row)
            cycle_time = time.perf_counter() - cycle_start
            elapsed += cycle_time
            row.update(cycle_time_s=cycle_time, time_s=elapsed)
            pending = None if "test_success" in row else row
            if pending is None:
                write_progress(row)
            if checkpoint_now:
                save_checkpoint(
                    out / "checkpoint.pt", checkpoint_state(cycle_index + 1, env_steps, elapsed)
                )

    finally:
        bar.close()
        evaluator.close()
    if cfg.plots:
        plot_curves([out], out / "success.png", title=f"{cfg.task}-{cfg.distribution}")
        plot_goals(out, out / "goals.png")
    return out


def write_proposals(path: Path, cycle_index: int, goals, targets) -> None:
    """One row per episode: its exploration goal and its target."""
    goal_dim = goals.shape[-1]
    fields = [f"goal_{d}" for d in range(goal_dim)] + [f"target_{d}" for d in range(goal_dim)]
    rows = [
        {
            "cycle": cycle_index,
            "env": i,
            **dict(zip(fields, torch.cat([g, t]).tolist(), strict=True)),
        }
        for i, (g, t) in enumerate(zip(goals, targets, strict=True))
    ]
    append_rows(path, ["cycle", "env", *fields], rows)


def _target_success(rollout: TensorDict, targets: torch.Tensor, reward_fn) -> float:
    final = rollout["next", "achieved_goal"][:, -1]
    return (reward_fn(final, targets) == 0).float().mean().item()


@hydra.main(version_base=None, config_path="config", config_name="hgg")
def main(cfg: Config) -> None:
    out = train(cfg)
    print(f"results in {out}")


if __name__ == "__main__":
    main()
