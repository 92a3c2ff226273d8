"""Two cores in one run: the cycle's evaluation overlapped with the next cycle's updates.

A cycle of the recipe runs its 1,000 DDPG updates, then 100 deterministic test
episodes. The test episodes only read a snapshot of the actor, so they can run
in a second process while the main process goes on with the next cycle
(evaluated policy and test seeds unchanged; only the logging order moves).

Here the evaluation runs in a spawned worker that holds its own 100 FetchPush
envs; the main process holds the updater (fused) and a buffer of Fetch-sized
synthetic episodes. ``sequential``: 1,000 updates, then send the actor's
state_dict and wait for the evaluation; ``overlapped``: send the snapshot,
run the 1,000 updates, then wait. Each process uses one thread; the two
orders alternate, figures are medians of wall-clock seconds.

Prints the figures and merges them under "overlap" into benchmarks/results.json.

Run: .venv/bin/python benchmarks/overlap.py [--repeats 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.multiprocessing as mp

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))

from evaluation import evaluate  # noqa: E402
from her_sampler import fetch_sized_episodes  # noqa: E402
from results_file import merge_results  # noqa: E402

from torchrl_hgg import make_env, make_reward_fn  # noqa: E402
from torchrl_hgg.agent import DDPGHERUpdater, HERDDPGLoss, make_actor_critic  # noqa: E402
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer  # noqa: E402

OBS, GOAL, ACTION, HORIZON, EVAL_EPISODES = 25, 3, 4, 50, 100
UPDATES, UPDATES_PER_TARGET = 1000, 20


def evaluation_worker(conn) -> None:
    torch.set_num_threads(1)
    env = make_env("FetchPush", "interval", num_envs=EVAL_EPISODES, seed=1)
    actor = make_actor_critic(OBS, GOAL, ACTION).actor
    conn.send("ready")
    while (state := conn.recv()) is not None:
        actor.load_state_dict(state)
        start = time.perf_counter()
        success, _ = evaluate(env, actor, HORIZON)
        conn.send((success, time.perf_counter() - start))
    env.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    nets = make_actor_critic(OBS, GOAL, ACTION)
    updater = DDPGHERUpdater(
        HERDDPGLoss(nets.actor, nets.critic),
        obs_normalizer=nets.obs_normalizer,
        goal_normalizer=nets.goal_normalizer,
    )
    buffer = TrajectoryReplayBuffer(
        sampler=HERSampler(make_reward_fn("FetchPush-v4")), capacity=1000, batch_size=256
    )
    buffer.extend(fetch_sized_episodes(1000, torch.Generator().manual_seed(0)))

    def updates() -> float:
        start = time.perf_counter()
        for step in range(UPDATES):
            updater.update(buffer.sample())
            if step % UPDATES_PER_TARGET == UPDATES_PER_TARGET - 1:
                updater.update_target()
        return time.perf_counter() - start

    ctx = mp.get_context("spawn")
    conn, child_conn = ctx.Pipe()
    worker = ctx.Process(target=evaluation_worker, args=(child_conn,), daemon=True)
    worker.start()
    assert conn.recv() == "ready"
    walls = {"sequential": [], "overlapped": []}
    update_s, eval_s = {k: [] for k in walls}, {k: [] for k in walls}
    for _ in range(args.repeats):
        for order in walls:
            start = time.perf_counter()
            if order == "sequential":
                update_s[order].append(updates())
                conn.send(nets.actor.state_dict())
                _, seconds = conn.recv()
            else:
                conn.send(nets.actor.state_dict())
                update_s[order].append(updates())
                _, seconds = conn.recv()
            eval_s[order].append(seconds)
            walls[order].append(time.perf_counter() - start)
    conn.send(None)
    worker.join()
    med = {k: statistics.median(v) for k, v in walls.items()}
    ratio = med["sequential"] / med["overlapped"]
    print(f"{UPDATES} updates + {EVAL_EPISODES} test episodes, median of {args.repeats}, s:")
    for order in walls:
        print(
            f"  {order:10s} wall {med[order]:6.2f}   updates {statistics.median(update_s[order]):6.2f}"
            f"   evaluation {statistics.median(eval_s[order]):6.2f}"
        )
    print(f"  sequential / overlapped: {ratio:.2f}x")
    data = {}
    data["overlap"] = {
        "updates": UPDATES,
        "eval_episodes": EVAL_EPISODES,
        "repeats": args.repeats,
        "threads_per_process": 1,
        **{f"{order}_wall_s": round(value, 3) for order, value in med.items()},
        **{
            f"{order}_updates_s": round(statistics.median(value), 3)
            for order, value in update_s.items()
        },
        **{
            f"{order}_evaluation_s": round(statistics.median(value), 3)
            for order, value in eval_s.items()
        },
        "sequential_over_overlapped": round(ratio, 3),
    }
    merge_results(data)


if __name__ == "__main__":
    main()
