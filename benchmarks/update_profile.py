"""Where one DDPG + HER update goes, operator by operator (``torch.profiler``).

The update of ``ddpg_update`` (batch 256, Fetch sizes, actor and critic
3x256) on the ``fused`` path (the recipe's default), one thread: after a
warm-up, ``--updates`` updates run under the profiler, and each operator's own
CPU time (``self_cpu_time_total``) is divided by the number of updates. The
matrix products (``addmm``, ``mm``) are the update's floor; what else is
there is what an update spends above it. The profiler's own bookkeeping adds
to every operator, so the total here is above ``ddpg_update``'s timing.

Prints the table and merges it under "update_profile" into
benchmarks/results.json.

Run: .venv/bin/python benchmarks/update_profile.py [--updates 50]
"""

from __future__ import annotations

import argparse

import torch
from ddpg_update import fetch_batch, make_updater
from results_file import merge_results
from torch.profiler import ProfilerActivity, profile

MATMULS = ("aten::addmm", "aten::mm")
SHOWN = 12


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    updater = make_updater("fused")
    batch = fetch_batch(torch.Generator().manual_seed(0))
    for _ in range(20):
        updater.update(batch)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.updates):
            updater.update(batch)
    # Leaf operators only: the Optimizer.step/zero_grad records hold others' time too.
    events = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    per_update = {e.key: e.self_cpu_time_total / args.updates / 1e3 for e in events}
    calls = {e.key: e.count / args.updates for e in events}
    total = sum(per_update.values())
    matmul = sum(per_update.get(key, 0.0) for key in MATMULS)
    ranked = sorted(per_update, key=per_update.get, reverse=True)
    print(f"One fused update, per update over {args.updates} profiled updates (1 thread):")
    print(f"  {'operator':32s} {'ms':>7s} {'share':>7s} {'calls':>6s}")
    for key in ranked[:SHOWN]:
        share = 100 * per_update[key] / total
        print(f"  {key:32s} {per_update[key]:7.3f} {share:6.1f}% {calls[key]:6.1f}")
    print(f"  all aten operators: {total:.3f} ms, of which matrix products {matmul:.3f} ms "
          f"({100 * matmul / total:.1f} %)")  # fmt: skip
    merge_results(
        {
            "update_profile": {
                "updates": args.updates,
                "threads": 1,
                "implementation": "fused",
                "aten_ms_per_update": round(total, 3),
                "matmul_ms_per_update": round(matmul, 3),
                "top_ms_per_update": {key: round(per_update[key], 4) for key in ranked[:SHOWN]},
                "calls_per_update": {key: calls[key] for key in ranked[:SHOWN]},
            }
        }
    )


if __name__ == "__main__":
    main()
