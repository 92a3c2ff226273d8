"""The shared results file of the benchmarks, ``benchmarks/results.json``."""

from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).with_name("results.json")


def load_results() -> dict:
    return json.loads(RESULTS.read_text()) if RESULTS.exists() else {}


def merge_results(sections: dict) -> None:
    """Replace these top-level keys, re-reading the file first so that keys other
    scripts wrote while this one ran survive."""
    data = load_results()
    data.update(sections)
    RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
