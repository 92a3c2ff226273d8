"""The success-rate oracle on a trained policy: the shared estimator's error against the exact one, and their costs.

Loads the actor of a trained run (a recipe checkpoint, e.g. HGG+EBP seed 4 of
FetchPush-interval at 2,000 episodes: its policy pushes from the curriculum
task's corner start to some of the square's goals and not to others, so its
success rates spread over [0, 1]) and judges 20 goals of FetchPush-curriculum
(or, with ``--task FetchPickAndPlace``, of FetchPickAndPlace-curriculum, whose
goals fill a 3-D box, half of them in the air) with:

- the exact estimator of appendix B.4 (100 goals in each ball), twice with
  different ball samples: the difference of the two is the exact estimator's
  own noise, the floor any estimator is compared against;
- the shared estimator at 500, 1,000 and 2,000 rollouts per query.

Per estimator: env steps, seconds, mean and 90th-percentile absolute error
against the first exact estimate, and how often it puts a goal on the other
side of the curriculum's band [0.1, 0.9] (accept vs reject) than the exact one;
for the shared estimator also the mean number of rollouts a ball caught. The
ball spans the goal coordinates that vary over the task's targets, as in the
recipe.

Prints the figures and merges them under "oracle" (FetchPush) or
"oracle_<task>" into benchmarks/results.json.

Run: .venv/bin/python benchmarks/oracle.py RUN_DIR [--task FetchPickAndPlace]
(RUN_DIR a run directory with checkpoint.pt, trained on the same task)
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import torch
import yaml
from omegaconf import OmegaConf
from results_file import merge_results

from torchrl_hgg import SuccessRateOracle, make_env, make_reward_fn, task_spec
from torchrl_hgg.envs import gym_envs

# recipes/ is not an installed package: importing it needs the repository root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes.factories import make_agent  # noqa: E402
from recipes.hgg import Config  # noqa: E402

GOALS = 20
SHARED = (500, 1000, 2000)


def load_actor(run_dir: Path):
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    cfg = OmegaConf.structured(
        Config(**{k: v for k, v in saved.items() if k in Config.__dataclass_fields__})
    )
    env = make_env(cfg.task, cfg.distribution, num_envs=2, seed=0)
    nets, loss_module, *_ = make_agent(cfg, env)
    try:
        state = torch.load(run_dir / "checkpoint.pt", weights_only=True)["components"]
    except pickle.UnpicklingError:  # a run of this project from before checkpoint format 2
        state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    loss_module.load_state_dict(state["loss_module"])
    return nets.actor, saved


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--task", choices=("FetchPush", "FetchPickAndPlace"), default="FetchPush")
    args = parser.parse_args()
    torch.set_num_threads(1)
    actor, saved = load_actor(args.run)
    if saved["task"] != args.task:
        parser.error(f"{args.run} was trained on {saved['task']}, not --task {args.task}")
    spec = task_spec(args.task, "curriculum")
    env = make_env(args.task, "curriculum", num_envs=100, seed=7)
    radius = gym_envs(env)[0].unwrapped.distance_threshold
    reset_goals = env.reset()["desired_goal"]
    ball_dims = torch.nonzero(reset_goals.std(0) > 1e-6).flatten().tolist()
    goals = reset_goals[:GOALS]

    def judge(name, **options):
        oracle = SuccessRateOracle(
            actor, env, make_reward_fn(spec.env_id), radius=radius, horizon=spec.horizon,
            ball_dims=ball_dims, **options,
        )  # fmt: skip
        start = time.perf_counter()
        rates = oracle.success_rate(goals)
        seconds = time.perf_counter() - start
        print(f"  {name:22s} {oracle.env_steps:7d} env steps {seconds:7.1f} s", flush=True)
        return rates, oracle.env_steps, seconds, oracle.ball_counts.float().mean().item()

    print(f"f(pi, g) of {GOALS} {args.task}-curriculum goals (ball over coordinates "
          f"{ball_dims}), actor of {args.run}:")  # fmt: skip
    exact, exact_steps, exact_seconds, _ = judge(
        "exact (100 per ball)", samples=100, generator=torch.Generator().manual_seed(1)
    )
    figures = {}
    runs = {"exact, other samples": {"samples": 100, "generator": torch.Generator().manual_seed(2)}}
    for rollouts in SHARED:
        runs[f"shared, {rollouts} rollouts"] = {
            "estimator": "shared",
            "shared_rollouts": rollouts,
            "generator": torch.Generator().manual_seed(3),
        }
    band = (exact >= 0.1) & (exact <= 0.9)
    for name, options in runs.items():
        rates, steps, seconds, per_ball = judge(name, **options)
        known = ~torch.isnan(rates)
        error = (rates - exact).abs()[known]
        flips = (((rates >= 0.1) & (rates <= 0.9)) != band)[known]
        figures[name] = {
            "env_steps": steps,
            "seconds": round(seconds, 1),
            "unknown": int((~known).sum()),
            "mean_abs_error": round(float(error.mean()), 4),
            "p90_abs_error": round(float(error.quantile(0.9)), 4),
            "band_disagreements": int(flips.sum()),
            "rollouts_per_ball": round(per_ball, 1),
        }
    print(
        f"exact rates: mean {exact.mean():.2f}, {int(band.sum())} of {GOALS} in [0.1, 0.9], "
        f"{int((exact > 0.9).sum())} above, {int((exact < 0.1).sum())} below"
    )
    for name, f in figures.items():
        print(
            f"  {name:24s} |error| mean {f['mean_abs_error']:.3f} p90 {f['p90_abs_error']:.3f}, "
            f"band disagreements {f['band_disagreements']}, unknown {f['unknown']}, "
            f"{f['rollouts_per_ball']:.1f} rollouts a ball, "
            f"{f['env_steps'] / exact_steps:.2f}x the exact env steps"
        )
    merge_results(
        {
            ("oracle" if args.task == "FetchPush" else f"oracle_{args.task}"): {
                "task": f"{args.task}-curriculum",
                "actor": str(args.run),
                "actor_method": f"{saved['method']}+{saved['prioritization']}",
                "goals": GOALS,
                "exact": {"env_steps": exact_steps, "seconds": round(exact_seconds, 1)},
                "exact_rates_in_band": int(band.sum()),
                "against_exact": figures,
            }
        }
    )


if __name__ == "__main__":
    main()
