"""Writes the reference runs that tests/test_invariance.py compares the recipe against.

Each configuration is a short FetchPush-interval run across the end of the
warm-up (6 cycles of K=4 episodes, updates from cycle 3 on). The reference
holds every column of progress.csv except the timings, and proposals.csv.
Regenerate only when a change is meant to alter learning, and say so:

    .venv/bin/python tests/data/make_invariance_reference.py
"""

from __future__ import annotations

import csv
import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from invariance import CONFIGS, TIMING_COLUMNS, run_config  # noqa: E402


def main() -> None:
    reference = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in CONFIGS.items():
            out = run_config(overrides, Path(tmp) / name)
            with open(out / "progress.csv", newline="") as f:
                progress = [
                    {k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                    for row in csv.DictReader(f)
                ]
            with open(out / "proposals.csv", newline="") as f:
                proposals = list(csv.DictReader(f))
            reference[name] = {"overrides": overrides, "progress": progress, "proposals": proposals}
            print(name, [row["loss_value"] for row in progress])
    (HERE / "invariance_reference.json").write_text(json.dumps(reference, indent=1) + "\n")


if __name__ == "__main__":
    main()
