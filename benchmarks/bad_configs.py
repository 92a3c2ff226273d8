"""A held-out list of bad configurations through the recipe's command line: one line each, fast.

Each configuration runs ``recipes/hgg.py`` as a user would (a fresh process,
``out`` in a fresh temporary folder) and passes when the process exits with
status 2 within the time limit, prints exactly one ``hgg.py: error:`` line
naming the key or value, prints no traceback, and leaves no output folder.
The list covers unknown names, wrong types, zero and negative sizes, absurd
sizes, task/distribution pairs the paper does not define and a resume
without a run; it is kept apart from the lists the tests use.

Prints one row per configuration (seconds, the message) and merges the
figures under "bad_configs" into benchmarks/results.json; exits 1 if any
configuration fails.

Run: .venv/bin/python benchmarks/bad_configs.py [--limit 10]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results_file import merge_results

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "hgg.py"

# (overrides, a word the message must contain: the key or the value)
HELD_OUT = [
    # unknown names
    (["task=FetchPushh"], "FetchPushh"),
    (["distribution=intervall"], "intervall"),
    (["method=HGG"], "HGG"),
    (["prioritization=energyy"], "energyy"),
    (["her_strategy=past"], "past"),
    (["logger=wandbb"], "wandbb"),
    (["+learning_rate=1e-3"], "learning_rate"),
    # wrong types
    (["episodes=1.5"], "1.5"),
    (["seed=abc"], "abc"),
    (["plots=maybe"], "maybe"),
    (["hgg_c=high"], "high"),
    # zero and negative sizes
    (["cycles=0"], "cycles"),
    (["epochs=-2"], "epochs"),
    (["batch_size=-1"], "batch_size"),
    (["pool_size=0"], "pool_size"),
    (["hidden_layers=0"], "hidden_layers"),
    (["noise_eps=-0.1"], "noise_eps"),
    (["actor_lr=0"], "actor_lr"),
    (["threads=-1"], "threads"),
    (["polyak=1"], "polyak"),
    # absurd sizes
    (["buffer_size=1000000000"], "MB"),
    (["eval_episodes=50000000"], "MB"),
    (["episodes=20000"], "buffer_size"),
    # pairs the paper does not define
    (["task=HandReach", "distribution=obstacle"], "obstacle"),
    (["task=FetchSlide", "distribution=curriculum"], "curriculum"),
    (["task=FetchPickAndPlace", "distance=crafted"], "crafted"),
    (["task=HandManipulateEggRotate", "distance=graph"], "graph"),
    # resume without a run
    (["resume=true"], "checkpoint"),
]


def check(overrides: list[str], word: str, limit: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        start = time.perf_counter()
        result = subprocess.run(
            [sys.executable, str(RECIPE), *overrides, f"out={out}"],
            capture_output=True,
            text=True,
            timeout=10 * limit,
        )
        seconds = time.perf_counter() - start
        errors = [line for line in result.stderr.splitlines() if line.startswith("hgg.py: error:")]
        problems = []
        if result.returncode != 2:
            problems.append(f"exit status {result.returncode}")
        if "Traceback" in result.stderr + result.stdout:
            problems.append("a traceback")
        if len(errors) != 1:
            problems.append(f"{len(errors)} error lines")
        elif word not in errors[0]:
            problems.append(f"the message does not name {word!r}")
        if seconds > limit:
            problems.append(f"{seconds:.1f} s")
        if out.exists():
            problems.append("an output folder")
    return {
        "overrides": " ".join(overrides),
        "seconds": round(seconds, 2),
        "message": errors[0] if errors else result.stderr.strip().splitlines()[-1:],
        "problems": problems,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=10.0, help="seconds allowed per rejection")
    args = parser.parse_args()
    rows = []
    for overrides, word in HELD_OUT:
        row = check(overrides, word, args.limit)
        verdict = "ok" if not row["problems"] else "FAIL: " + ", ".join(row["problems"])
        print(f"{row['overrides']:48s} {row['seconds']:5.1f} s  {verdict}\n    {row['message']}")
        rows.append(row)
    failed = [row for row in rows if row["problems"]]
    seconds = [row["seconds"] for row in rows]
    print(
        f"{len(rows) - len(failed)} of {len(rows)} rejected as one line; seconds per rejection: "
        f"median {statistics.median(seconds):.1f}, max {max(seconds):.1f} (limit {args.limit:g})"
    )
    merge_results(
        {
            "bad_configs": {
                "configurations": len(rows),
                "passed": len(rows) - len(failed),
                "median_seconds": round(statistics.median(seconds), 2),
                "max_seconds": round(max(seconds), 2),
                "limit_seconds": args.limit,
                "rows": rows,
            }
        }
    )
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
