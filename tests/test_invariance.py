"""The recipe's figures do not change by accident: short runs against a stored reference.

The references (``tests/data/invariance_reference_<capability>.json``, one per
kind of CPU kernels torch dispatches to) are made by ``tests/invariance.py``; a
change meant to alter learning regenerates them and says so, any other change
must leave every column equal. On a CPU kind with no reference the check is
skipped, naming the kind: its figures differ from every stored one in the 7th
digit, which says nothing about the code.
"""

import csv
import json
from pathlib import Path

import pytest
from invariance import CONFIGS, TIMING_COLUMNS, reference_path, run_config

# Progress columns newer than the reference.
ADDED_COLUMNS = ("task_set_distance", "oracle_env_steps", "curriculum_accepted")
REFERENCE = json.loads(reference_path().read_text()) if reference_path().exists() else {}


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_every_reference_covers_every_configuration():
    paths = sorted((Path(__file__).parent / "data").glob("invariance_reference_*.json"))
    assert paths, "no invariance reference at all"
    for path in paths:
        assert sorted(json.loads(path.read_text())) == sorted(CONFIGS), path.name


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_run_matches_reference(tmp_path, name):
    if not REFERENCE:
        pytest.skip(f"no invariance reference for this CPU's kernels: {reference_path().name}")
    reference = REFERENCE[name]
    assert reference["overrides"] == CONFIGS[name], "the reference was made with other overrides"
    out = run_config(reference["overrides"], tmp_path / name)
    rows = read_rows(out / "progress.csv")
    # Columns added since the reference was made are new figures, not changed ones.
    columns = list(reference["progress"][0])
    progress = [{k: row[k] for k in columns} for row in rows]
    assert set(rows[0]) - set(columns) - set(TIMING_COLUMNS) <= set(ADDED_COLUMNS)
    # Updates start inside the run: the warm-up's end is part of what is compared.
    assert progress[0]["loss_value"] == "nan" and progress[-1]["loss_value"] != "nan"
    assert progress == reference["progress"]
    assert read_rows(out / "proposals.csv") == reference["proposals"]
