"""Import time: what ``import torchrl_hgg`` adds over ``import torchrl.envs``.

Each statement runs in a fresh interpreter, which times its own import with
``time.perf_counter`` (interpreter start-up left out): ``import torchrl.envs``
(what any TorchRL user pays), ``import torchrl_hgg``, and
``import torchrl_hgg, torchrl_hgg.envs.fetch``: the package with the
simulators (gymnasium-robotics and the Fetch envs), what ``import torchrl_hgg``
loaded before it left them to the first env made. The statements run in turn,
``--repeats`` times, so that a load that changes during the run affects all of
them alike; figures are medians.

Prints the figures and writes them to benchmarks/import_time.json.

Run: .venv/bin/python benchmarks/import_time.py [--repeats 9]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

import torch

RESULTS = Path(__file__).with_name("import_time.json")
STATEMENTS = {
    "torchrl.envs": "import torchrl.envs",
    "torchrl_hgg": "import torchrl_hgg",
    "torchrl_hgg with the simulators": "import torchrl_hgg, torchrl_hgg.envs.fetch",
}


def import_seconds(statement: str) -> float:
    code = (
        f"import time\nstart = time.perf_counter()\n{statement}\nprint(time.perf_counter() - start)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(done.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    seconds = {name: [] for name in STATEMENTS}
    for _ in range(args.repeats):
        for name, statement in STATEMENTS.items():
            seconds[name].append(import_seconds(statement))
    medians = {name: statistics.median(values) for name, values in seconds.items()}
    added = medians["torchrl_hgg"] - medians["torchrl.envs"]
    saved = medians["torchrl_hgg with the simulators"] - medians["torchrl_hgg"]
    print(f"Import seconds, median of {args.repeats} fresh interpreters:")
    for name, value in medians.items():
        print(
            f"  {name:36s} {value:6.2f} s  (min {min(seconds[name]):.2f}, max {max(seconds[name]):.2f})"
        )
    print(
        f"import torchrl_hgg adds {added:.2f} s to import torchrl.envs "
        f"({added / medians['torchrl.envs']:.1%} of it); "
        f"{saved:.2f} s less than with the simulators"
    )
    results = {
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "python": platform.python_version(),
        "load_average_before": round(load_before, 2),
        "repeats": args.repeats,
        "median_seconds": {name: round(value, 3) for name, value in medians.items()},
        "seconds": {name: [round(v, 3) for v in values] for name, values in seconds.items()},
        "added_seconds": round(added, 3),
        "added_ratio": round(added / medians["torchrl.envs"], 3),
        "saved_seconds_vs_with_simulators": round(saved, 3),
    }
    RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
