"""Whether stacked seeds learn as single runs do: issue #43's two criteria, checked.

    python results/stack_equivalence.py \
        --stacked results/fetchpush_interval_stacked/hgg+ebp-s* \
        --single results/fetchpush_interval_episode/hgg+ebp-s*

A stacked seed is not its single run bit for bit (its exploration streams are
its own, and batched products round differently: docs/design.md, "Stacked
seeds"), so the question is statistical. The criteria: the stacked seeds'
median test success lies inside the single runs' 20-80% band (appendix B.2's
band over seeds) at every ``--every`` episodes, and the median episodes to
``--threshold`` of the two groups are within ``--tolerance`` of each other
(relative to the single runs'). Prints a table and the verdict; exit code 1
if a criterion fails.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recipes.plot import align_seeds, first_reached, read_csv  # noqa: E402


def group(run_dirs: list[Path], label: str) -> tuple[np.ndarray, np.ndarray]:
    runs = []
    for run_dir in run_dirs:
        progress = read_csv(run_dir / "progress.csv")
        runs.append((run_dir, progress["episode"], progress["test_success"]))
    return align_seeds(label, runs)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stacked", nargs="+", type=Path, required=True)
    parser.add_argument("--single", nargs="+", type=Path, required=True)
    parser.add_argument("--every", type=int, default=250, help="episodes between checks")
    parser.add_argument("--threshold", type=float, default=0.5)
    parser.add_argument("--tolerance", type=float, default=0.15)
    args = parser.parse_args(argv)
    stacked_episodes, stacked = group(args.stacked, "stacked")
    single_episodes, single = group(args.single, "single")
    length = min(len(stacked_episodes), len(single_episodes))
    if not np.array_equal(stacked_episodes[:length], single_episodes[:length]):
        parser.error("the two groups log different episode counts per cycle")
    episodes = stacked_episodes[:length]
    checks = [e for e in range(args.every, int(episodes[-1]) + 1, args.every) if e in episodes]
    print(f"stacked: {stacked.shape[0]} seeds; single: {single.shape[0]} seeds")
    print("| episodes | stacked median | single 20th-80th | inside |")
    print("| --- | --- | --- | --- |")
    inside_all = True
    for at in checks:
        column = int(np.flatnonzero(episodes == at)[0])
        median = float(np.median(stacked[:, column]))
        low, high = np.percentile(single[:, column], [20, 80])
        inside = bool(low <= median <= high)
        inside_all &= inside
        print(f"| {at} | {median:.2f} | [{low:.2f}, {high:.2f}] | {'yes' if inside else 'NO'} |")
    reach = [
        float(np.median(first_reached(episodes, values[:, :length], args.threshold)))
        for values in (stacked, single)
    ]
    gap = abs(reach[0] - reach[1]) / reach[1] if np.isfinite(reach).all() else float("inf")
    close = gap <= args.tolerance
    print(
        f"median episodes to {args.threshold}: stacked {reach[0]:.0f}, single {reach[1]:.0f} "
        f"(gap {gap:.1%}, allowed {args.tolerance:.0%}): {'yes' if close else 'NO'}"
    )
    verdict = inside_all and close
    print(f"equivalent by both criteria: {'yes' if verdict else 'no'}")
    return 0 if verdict else 1


if __name__ == "__main__":
    sys.exit(main())
