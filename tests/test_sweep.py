"""The sweep tool: which runs it plans, how it names them, and a tiny sweep end to end."""

import csv
import json
import os
import sys
from datetime import datetime, timedelta

import pytest
import yaml

from recipes import sweep


def test_grid_plans_one_run_per_value_and_seed(tmp_path):
    grid = sweep.parse_grid(["hgg_c=0,3", "hgg_L=1,5"], ["epochs=1", "cycles=2"])
    queue = sweep.plan_runs(tmp_path, ["hgg+ebp"], [0, 1], grid, ["epochs=1", "cycles=2"])
    names = [run_dir.name for run_dir, _ in queue]
    assert names[:4] == [
        "hgg+ebp-hgg_c-0-hgg_L-1-s0",
        "hgg+ebp-hgg_c-0-hgg_L-5-s0",
        "hgg+ebp-hgg_c-3-hgg_L-1-s0",
        "hgg+ebp-hgg_c-3-hgg_L-5-s0",
    ]
    assert len(names) == 8 and names[-1] == "hgg+ebp-hgg_c-3-hgg_L-5-s1"
    command = queue[2][1]
    assert {"method=hgg", "prioritization=energy", "hgg_c=3", "hgg_L=1", "seed=0"} <= set(command)
    # Without a grid the names are those of the committed sweeps.
    plain = sweep.plan_runs(tmp_path, ["her"], [4], {}, [])
    assert [run_dir.name for run_dir, _ in plain] == ["her-s4"]


def test_finished_runs_are_skipped_and_checkpointed_ones_resumed(tmp_path):
    done, interrupted = tmp_path / "her-s0", tmp_path / "her-s1"
    for run_dir, cycles in ((done, 2), (interrupted, 1)):
        run_dir.mkdir()
        with open(run_dir / "progress.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, ["cycle"])
            writer.writeheader()
            writer.writerows({"cycle": i} for i in range(cycles))
    (interrupted / "checkpoint.pt").touch()
    queue = sweep.plan_runs(tmp_path, ["her"], [0, 1, 2], {}, ["epochs=1", "cycles=2"])
    # Whether a run resumes is decided when it starts (a retried run resumes its own attempt).
    launched = [(d.name, "resume=true" in sweep.with_resume(d, c)) for d, c in queue]
    assert launched == [("her-s1", True), ("her-s2", False)]


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("hgg_cc=1,2", "no key 'hgg_cc'"),
        ("hgg_c=", "at least one value"),
        ("seed=1,2", "already set by the sweep"),
        ("cycles=1,2", "already set by the sweep or its overrides"),
    ],
)
def test_bad_grids_are_refused(entry, message):
    with pytest.raises(ValueError, match=message):
        sweep.parse_grid([entry], ["cycles=2"])


def test_tiny_sweep_end_to_end(tmp_path):
    sweep.main(
        [
            "--root", str(tmp_path), "--methods", "hgg", "--seeds", "0", "--grid", "hgg_c=0,5",
            "--parallel", "2",
            "--", "epochs=1", "cycles=1", "episodes=2", "eval_episodes=2", "warmup_steps=50",
            "updates_per_episode=1", "batch_size=8", "hidden_size=8", "plots=false",
        ]
    )  # fmt: skip
    for value in ("0", "5"):
        run_dir = tmp_path / f"hgg-hgg_c-{value}-s0"
        assert float(yaml.safe_load((run_dir / "config.yaml").read_text())["hgg_c"]) == float(value)
        assert (run_dir / "progress.csv").exists()
    assert (tmp_path / "success.png").exists()


def test_the_figure_leaves_out_runs_in_flight_and_is_not_redrawn_when_nothing_ran(tmp_path):
    command = [
        "--root", str(tmp_path), "--methods", "hgg", "--seeds", "0", "--parallel", "1",
        "--", "epochs=1", "cycles=1", "episodes=2", "eval_episodes=2", "warmup_steps=50",
        "updates_per_episode=1", "batch_size=8", "hidden_size=8", "plots=false",
    ]  # fmt: skip
    sweep.main(command)
    finished = tmp_path / "hgg-s0"
    in_flight = tmp_path / "her-s0"
    in_flight.mkdir()
    config = yaml.safe_load((finished / "config.yaml").read_text())
    (in_flight / "config.yaml").write_text(yaml.safe_dump({**config, "cycles": 3}))
    (in_flight / "progress.csv").write_text((finished / "progress.csv").read_text())
    assert sweep.finished_runs(tmp_path) == [finished]

    figure = tmp_path / "success.png"
    figure.unlink()
    sweep.main(command)  # every run of this sweep is done: nothing new to draw
    assert not figure.exists()


def test_dry_run_prints_the_grid_and_its_cost(tmp_path, capsys):
    sweep.main(
        ["--root", str(tmp_path), "--methods", "hgg", "her", "--seeds", "0", "1", "--dry-run",
         "--", "epochs=1", "cycles=40"]
    )  # fmt: skip
    out = capsys.readouterr().out
    # 4 runs x 40 cycles of one core each, at the measured seconds per FetchPush cycle.
    hours = 4 * 40 * sweep.seconds_per_cycle("FetchPush") / 3600
    assert f"4 runs to go, about {hours:.1f} core-hours" in out
    assert not any(tmp_path.iterdir())


def test_dry_run_counts_the_cycles_still_to_go(tmp_path, capsys):
    run_dir = tmp_path / "her-s0"
    run_dir.mkdir()
    # A run stopped after 30 of its 40 cycles: 10 to go (the header is not a cycle).
    (run_dir / "progress.csv").write_text("cycle\n" + "".join(f"{i}\n" for i in range(30)))
    command = ["--root", str(tmp_path), "--methods", "her", "--seeds", "0", "--dry-run",
               "--", "epochs=1", "cycles=40"]  # fmt: skip
    per_cycle = sweep.seconds_per_cycle("FetchPush") / 3600
    sweep.main(command)  # without a checkpoint it starts again: all 40 cycles
    assert f"1 runs to go, about {40 * per_cycle:.1f} core-hours" in capsys.readouterr().out
    (run_dir / "checkpoint.pt").touch()
    sweep.main(command)
    assert f"1 runs to go, about {10 * per_cycle:.1f} core-hours" in capsys.readouterr().out

    def stopped_after(cycles, budget):
        (run_dir / "config.yaml").write_text(
            yaml.safe_dump({"epochs": 1, "cycles": budget, "checkpoint_every": 5})
        )
        (run_dir / "progress.csv").write_text("cycle\n" + "".join(f"{i}\n" for i in range(cycles)))
        return sweep.resumed_cycles(run_dir)

    # Killed after 33 of 40 cycles: the checkpoint holds 30, so 3 are trained again.
    assert stopped_after(33, 40) == 30
    # Finished at 33 (the last cycle checkpoints) and now extended to 40: all 33 kept.
    assert stopped_after(33, 33) == 33
    (run_dir / "checkpoint.pt").unlink()
    assert sweep.resumed_cycles(run_dir) == 0


def test_a_curriculum_cycle_costs_its_oracle_rollouts_too():
    her = [sys.executable, "hgg.py", "method=her", "distribution=curriculum", "epochs=1",
           "cycles=10"]  # fmt: skip
    curriculum = [*her[:2], "method=curriculum", *her[3:]]
    shared = sweep.oracle_seconds_per_cycle({"method": "curriculum"})
    # The shared estimator's 1,000 rollouts of T = 50 steps, at the batched step rate.
    assert shared > 0 and sweep.oracle_seconds_per_cycle({"method": "her"}) == 0
    assert sweep.core_hours(curriculum) == pytest.approx(sweep.core_hours(her) + 10 * shared / 3600)
    exact = sweep.oracle_seconds_per_cycle({"method": "curriculum", "oracle_estimator": "exact"})
    assert exact == pytest.approx(10 * shared)  # 100 candidates x 100 samples: 10x the rollouts
    padded = sweep.oracle_seconds_per_cycle(
        {"method": "curriculum", "oracle_rollouts": "950", "oracle_envs": "100"}
    )
    assert padded == pytest.approx(shared)  # 950 rollouts run as 10 batches of 100
    per_rollout = {"method": "curriculum", "schedule": "cycle", "episodes": "50"}
    assert sweep.oracle_seconds_per_cycle({**per_rollout, "rollout_batch": "10"}) == pytest.approx(
        5 * shared
    )  # one proposal per rollout of 10 episodes


def test_the_sweeps_figure_splits_by_every_key_the_roots_runs_differ_in(tmp_path):
    def run(name, **config):
        run_dir = tmp_path / name
        run_dir.mkdir()
        (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
        return run_dir

    runs = [
        run("a", seed=0, method="hgg", hgg_c=3.0, distance="crafted", cycles=100, threads=1),
        run("b", seed=1, method="her", hgg_c=3.0, distance="euclidean", cycles=60, threads=2),
        run("c", seed=0, method="hgg", hgg_c=3.0, distance="graph", cycles=60, threads=1),
    ]
    # seed, method and the keys a resume may change (cycles, threads) are not experiments.
    assert sweep.differing_keys(runs) == ["distance"]
    old = run("d", seed=0, method="hgg", hgg_c=1.0, cycles=60)  # predates the distance key
    assert sweep.differing_keys([*runs, old]) == ["hgg_c"]


RAY_TINY = [
    "epochs=1", "cycles=3", "episodes=2", "eval_episodes=2", "warmup_steps=50",
    "updates_per_episode=1", "batch_size=8", "hidden_size=8", "plots=false", "checkpoint_every=1",
]  # fmt: skip


def test_seconds_per_cycle_falls_back_without_a_measurement(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "RESULTS_FILE", tmp_path / "missing.json")
    assert sweep.seconds_per_cycle("FetchPush") == sweep.SECONDS_PER_CYCLE["Fetch"]
    assert sweep.seconds_per_cycle("HandReach") == sweep.SECONDS_PER_CYCLE["Hand"]
    (tmp_path / "results.json").write_text(
        json.dumps({"run_resources": {"tasks": {"HandReach": {"seconds_per_cycle": 12.5}}}})
    )
    monkeypatch.setattr(sweep, "RESULTS_FILE", tmp_path / "results.json")
    assert sweep.seconds_per_cycle("HandReach") == 12.5


def _logged_run(run_dir, method, cycle_times, budget):
    """A run directory whose log says each cycle took ``cycle_times`` seconds."""
    run_dir.mkdir(parents=True)
    config = {"method": method, "prioritization": "none", "episodes": 50, "epochs": 1,
              "cycles": budget, "checkpoint_every": 5}  # fmt: skip
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    rows = "".join(f"{i},{t}\n" for i, t in enumerate(cycle_times))
    (run_dir / "progress.csv").write_text("cycle,cycle_time_s\n" + rows)


def test_a_run_starts_only_if_it_should_end_by_the_deadline(tmp_path, capsys):
    def command(method, seed, cycles):
        return [sys.executable, "hgg.py", *sweep.METHODS[method], f"seed={seed}", "epochs=1",
                f"cycles={cycles}"]  # fmt: skip

    # Two finished HER runs: the later one (100 s a cycle, the median of its
    # cycles) stands for this machine.
    _logged_run(tmp_path / "her-s3", "her", [30.0, 30.0], budget=2)
    _logged_run(tmp_path / "her-s0", "her", [10.0, 100.0, 100.0, 200.0], budget=4)
    os.utime(tmp_path / "her-s3" / "progress.csv", (0, 0))
    # An unfinished one with no checkpoint: it starts again, at its own 60 s a cycle.
    _logged_run(tmp_path / "her-s1", "her", [60.0, 60.0], budget=40)
    own = sweep.seconds_to_go(tmp_path / "her-s1", command("her", 1, 40))
    sibling = sweep.seconds_to_go(tmp_path / "her-s2", command("her", 2, 5))
    assert (own, sibling) == (40 * 60.0, 5 * 100.0)
    # HGG has no measured sibling: the dry run's estimate.
    hgg = command("hgg", 0, 5)
    assert sweep.measured_seconds_per_cycle(tmp_path / "hgg-s0", hgg) is None
    assert sweep.seconds_to_go(tmp_path / "hgg-s0", hgg) == pytest.approx(
        sweep.core_hours(hgg) * 3600
    )

    queue = [
        (tmp_path / "her-s1", command("her", 1, 40)),
        (tmp_path / "her-s2", command("her", 2, 5)),
    ]
    now = datetime(2026, 12, 19, 20, 0)
    picked = sweep.pop_next_fitting(queue, now + timedelta(seconds=1000), now)
    assert picked[0] == tmp_path / "her-s2" and queue == []
    assert f"left for later: {tmp_path / 'her-s1'} needs about 40 min" in capsys.readouterr().out
    assert sweep.pop_next_fitting([(tmp_path / "her-s1", command("her", 1, 40))], None, now)


def test_a_sweep_with_no_run_that_fits_its_deadline_starts_none(tmp_path, capsys):
    soon = (datetime.now() + timedelta(minutes=2)).strftime("%Y-%m-%dT%H:%M:%S")
    sweep.main(["--root", str(tmp_path), "--methods", "her", "--seeds", "0", "--deadline", soon,
                "--", "epochs=1", "cycles=40"])  # fmt: skip
    assert "left for later" in capsys.readouterr().out
    assert not any(tmp_path.iterdir())  # no run directory, no figure


@pytest.mark.parametrize(
    ("text", "message"),
    [("tonight", "must be a time like"), ("2020-01-01T00:00", "has passed")],
)
def test_bad_deadlines_are_refused(text, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        sweep.main(["--root", str(tmp_path), "--deadline", text, "--", "cycles=1"])
    assert message in capsys.readouterr().err
    now = datetime(2026, 12, 19, 20, 0)
    assert sweep.parse_deadline("21:50", now) == datetime(2026, 12, 19, 21, 50)
    with pytest.raises(SystemExit):
        sweep.main(
            ["--root", str(tmp_path), "--engine", "ray", "--deadline", "23:59", "--", "cycles=1"]
        )
    assert "local engine only" in capsys.readouterr().err


def test_a_failed_attempt_raises_with_the_end_of_its_log_and_the_next_one_resumes(tmp_path):
    run_dir = tmp_path / "her-s0"
    failing = [sys.executable, "-c", "import sys; print('simulator exploded'); sys.exit(3)"]
    with pytest.raises(RuntimeError, match=r"exited with 3 \(settings: .*\): .*simulator exploded"):
        sweep.run_once(run_dir, failing)
    (run_dir / "checkpoint.pt").touch()  # what the attempt left behind
    sweep.run_once(run_dir, [sys.executable, "-c", "import sys; sys.exit(0)"])
    attempts = [
        line
        for line in (run_dir / "train.log").read_text().splitlines()
        if line.startswith("sweep:")
    ]
    assert len(attempts) == 2 and "resume=true" not in attempts[0] and "resume=true" in attempts[1]


# Runs the recipe; the first attempt of her-s1 is killed once its first checkpoint is on disk.
KILL_ONCE = """
import pathlib, subprocess, sys, time
args = sys.argv[1:]
out = pathlib.Path(next(a.split("=", 1)[1] for a in args if a.startswith("out=")))
command = [sys.executable, {recipe!r}, *args]
marker = out / "killed-once"
if out.name != "her-s1" or marker.exists():
    sys.exit(subprocess.run(command).returncode)
child = subprocess.Popen(command)
while not (out / "checkpoint.pt").exists() and child.poll() is None:
    time.sleep(0.05)
child.kill()
child.wait()
marker.touch()
sys.exit(9)
"""


def test_ray_engine_runs_a_tiny_grid_and_resumes_a_killed_run(tmp_path, monkeypatch):
    pytest.importorskip("ray", reason="the sweep extra (.[sweep]) provides Ray")
    wrapper = tmp_path / "kill_once.py"
    wrapper.write_text(KILL_ONCE.format(recipe=str(sweep.RECIPE)))
    monkeypatch.setattr(sweep, "RECIPE", wrapper)
    root = tmp_path / "grid"
    sweep.main(
        ["--root", str(root), "--engine", "ray", "--retries", "1", "--methods", "hgg", "her",
         "--seeds", "0", "1", "--", *RAY_TINY]
    )  # fmt: skip
    for name in ("hgg-s0", "her-s0", "hgg-s1", "her-s1"):
        assert sweep.finished_cycles(root / name) == 3, name
    killed = root / "her-s1"
    assert (killed / "killed-once").exists()
    attempts = [
        line
        for line in (killed / "train.log").read_text().splitlines()
        if line.startswith("sweep:")
    ]
    assert len(attempts) == 2 and attempts[1].endswith("resume=true")
    with open(killed / "progress.csv") as f:
        assert [row["cycle"] for row in csv.DictReader(f)] == ["0", "1", "2"]
