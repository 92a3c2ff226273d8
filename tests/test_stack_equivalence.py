"""results/stack_equivalence.py: the verdict on stacked against single seeds (issue #43)."""

import csv
import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "results" / "stack_equivalence.py"
spec = importlib.util.spec_from_file_location("stack_equivalence", SCRIPT)
stack_equivalence = importlib.util.module_from_spec(spec)
spec.loader.exec_module(stack_equivalence)


def runs(root: Path, name: str, curves: list[list[float]]) -> list[str]:
    """Run folders whose test success over cycles of 50 episodes is each curve."""
    dirs = []
    for seed, curve in enumerate(curves):
        run_dir = root / f"{name}-s{seed}"
        run_dir.mkdir(parents=True)
        with open(run_dir / "progress.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["cycle", "episode", "test_success"])
            writer.writeheader()
            for cycle, success in enumerate(curve):
                writer.writerow(
                    {"cycle": cycle, "episode": 50 * (cycle + 1), "test_success": success}
                )
        dirs.append(str(run_dir))
    return dirs


RISING = [[min(1.0, max(0.0, (c - 8 - s) / 6)) for c in range(20)] for s in range(5)]


def test_groups_that_learn_alike_are_equivalent(tmp_path, capsys):
    stacked = runs(tmp_path, "stacked", RISING)
    single = runs(tmp_path, "single", RISING[::-1])
    assert stack_equivalence.main(["--stacked", *stacked, "--single", *single]) == 0
    assert "equivalent by both criteria: yes" in capsys.readouterr().out


def test_a_stacked_group_that_learns_later_fails_both_criteria(tmp_path, capsys):
    late = [[0.0] * 6 + curve[:-6] for curve in RISING]
    stacked = runs(tmp_path, "stacked", late)
    single = runs(tmp_path, "single", RISING)
    assert stack_equivalence.main(["--stacked", *stacked, "--single", *single]) == 1
    printed = capsys.readouterr().out
    assert "| NO |" in printed and "allowed 15%): NO" in printed
