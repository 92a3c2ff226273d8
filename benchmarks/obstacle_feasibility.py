"""Can FetchPush-obstacle be solved within its 50 steps? A scripted pusher around the wall's free end.

A hand-written controller (no learning) pushes the object in three strokes:
+x past the wall's free end, +y over to the goal's side, -x back to the goal,
lifting the gripper over the object between strokes. Each waypoint is
reached by a proportional move clipped to the action bounds. It is crude (no
tuning beyond one pass, no braking, so the object often slides on or off the
table), so its success rate is a lower bound on what the task allows, not an
estimate of it; one solved reset shows the horizon is long enough.

Prints each reset's outcome and merges the summary under
"obstacle_feasibility" into benchmarks/results.json.

Run: .venv/bin/python benchmarks/obstacle_feasibility.py [--resets 20]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from results_file import merge_results

import torchrl_hgg  # noqa: F401  (registers the tasks)
from torchrl_hgg.envs.tasks import env_id

HOVER, BEHIND, PAST_WALL = 0.08, 0.06, 0.07


def strokes(goal: np.ndarray):
    """(side the gripper starts from, push target, done test) per stroke, relative to the object."""
    return [
        (np.array([-BEHIND, 0, 0]), np.array([0.05, 0, 0]), lambda rel, obj: rel[0] > PAST_WALL),
        (np.array([0, -BEHIND, 0]), np.array([0, 0.05, 0]), lambda rel, obj: obj[1] > goal[1]),
        (np.array([BEHIND, 0, 0]), None, lambda rel, obj: False),
    ]


def run(env, seed: int) -> tuple[bool, float, int]:
    obs, _ = env.reset(seed=seed)
    origin, goal = env.table_origin, obs["desired_goal"]
    plan = strokes(goal)
    stroke, stage = 0, "above"
    info = {}
    for _ in range(50):
        grip, obj = obs["observation"][:3], obs["observation"][3:6]
        # A waypoint reached hands over to the next one within the same step.
        while True:
            side, push, done = plan[stroke]
            if stage == "above":
                target = obj + side + np.array([0, 0, HOVER])
                if np.linalg.norm((grip - target)[:2]) >= 0.015:
                    break
                stage = "down"
            if stage == "down":
                target = obj + side
                if abs(grip[2] - obj[2]) >= 0.01:
                    break
                stage = "push"
            if push is None:
                target = np.array([goal[0] - 0.05, goal[1], obj[2]])
                break
            target = obj + push
            if not done(obj - origin, obj):
                break
            stroke, stage = stroke + 1, "above"
        action = np.zeros(4, dtype=np.float32)
        action[:3] = np.clip((target - grip) / 0.05, -1, 1)
        action[3] = -1.0
        obs, _, _, _, info = env.step(action)
    return bool(info["is_success"]), float(np.linalg.norm(obs["achieved_goal"] - goal)), stroke


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resets", type=int, default=20)
    args = parser.parse_args()
    env = gym.make(env_id("FetchPush", "obstacle")).unwrapped
    outcomes = [run(env, seed) for seed in range(args.resets)]
    for seed, (success, distance, stroke) in enumerate(outcomes):
        print(f"reset {seed:2d}: success {int(success)}, final distance {distance:.3f} m, "
              f"reached stroke {stroke + 1} of 3")  # fmt: skip
    solved = sum(success for success, _, _ in outcomes)
    distances = [distance for _, distance, _ in outcomes]
    print(f"solved {solved} of {args.resets}; final distance median {np.median(distances):.3f} m")
    merge_results(
        {
            "obstacle_feasibility": {
                "resets": args.resets,
                "solved": solved,
                "final_distance_median_m": round(float(np.median(distances)), 3),
                "final_distance_min_m": round(float(min(distances)), 3),
            }
        }
    )


if __name__ == "__main__":
    main()
