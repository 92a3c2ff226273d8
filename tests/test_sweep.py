"""The sweep tool: which runs it plans, how it names them, and a tiny sweep end to end."""

import csv
import json
import sys
import time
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


def test_a_yaml_file_is_read_again_once_it_changes_and_its_copy_is_the_callers(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump({"cycles": 20}))
    first = sweep.read_yaml(path)
    first["cycles"] = 0  # a caller's change stays out of the next read
    assert sweep.read_yaml(path) == {"cycles": 20}
    path.write_text(yaml.safe_dump({"cycles": 120, "epochs": 1}))  # a run extended
    assert sweep.read_yaml(path) == {"cycles": 120, "epochs": 1}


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


def _logged_run(run_dir, method, times, budget, *, cpu="AVX2", started="2026-12-19T10:00:00",
                prioritization="none", episodes=50, warmup=1):  # fmt: skip
    """A run directory whose log says each cycle took ``times`` seconds, the first
    ``warmup`` without updates; ``cpu=None`` leaves out ``machine.yaml`` (an older run)."""
    run_dir.mkdir(parents=True)
    config = {"method": method, "prioritization": prioritization, "episodes": episodes,
              "epochs": 1, "cycles": budget, "checkpoint_every": 2}  # fmt: skip
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    rows = "".join(f"{i},{'nan' if i < warmup else 0.1},{t}\n" for i, t in enumerate(times))
    (run_dir / "progress.csv").write_text("cycle,loss_value,cycle_time_s\n" + rows)
    if cpu is not None:
        start = {"started": started, "cpu_capability": cpu}
        (run_dir / "machine.yaml").write_text(yaml.safe_dump({"starts": [start]}))


def _command(method, seed, cycles):
    return [sys.executable, "hgg.py", *sweep.METHODS[method], f"seed={seed}", "epochs=1",
            f"cycles={cycles}"]  # fmt: skip


def _with_overhead(seconds):
    return (sweep.STARTUP_SECONDS + seconds) * sweep.MARGIN


@pytest.fixture
def measured_root(tmp_path, monkeypatch):
    """A sweep root on an AVX2 machine whose finished HER runs were timed on several kinds."""
    monkeypatch.setattr(sweep, "this_cpu", lambda: "AVX2")
    monkeypatch.setattr(sweep, "RESULTS_DIR", tmp_path / "no-results")
    root = tmp_path / "results" / "sweep"
    # The latest finished HER run of this kind: 10 s warm-up, then 100, 100, 200 s.
    _logged_run(root / "her-s0", "her", [10.0, 100.0, 100.0, 200.0], 4)
    # Older, of another CPU kind, or of other settings: not this machine's HER figure.
    _logged_run(root / "her-s3", "her", [30.0] * 4, 4, started="2026-12-19T09:00:00")
    _logged_run(root / "her-s4", "her", [1.0] * 4, 4, cpu="AVX512", started="2026-12-19T12:00:00")
    _logged_run(root / "her-s8", "her", [1.0] * 4, 4, cpu=None)
    assert [sweep.run_cpu(root / n) for n in ("her-s0", "her-s8")] == ["AVX2", "AVX512"]
    _logged_run(root / "her-s5", "her", [1.0] * 4, 4, episodes=25, started="2026-12-19T10:30:00")
    _logged_run(root / "her-s6", "her", [1.0] * 4, 4, prioritization="energy",
                started="2026-12-19T11:00:00")  # fmt: skip
    return root


def test_the_time_a_run_needs_is_measured_on_this_kind_of_cpu(measured_root):
    root = measured_root
    # A new run of the same budget takes its sibling's cycles, warm-up included.
    assert sweep.seconds_to_go(root / "her-s2", _command("her", 2, 4)) == _with_overhead(410.0)
    # A longer budget: the sibling's cycles, then its trained pace (median 100 s).
    assert sweep.seconds_to_go(root / "her-s7", _command("her", 7, 10)) == _with_overhead(
        410.0 + 6 * 100.0
    )
    # A run resumed after 2 of 4 cycles (its checkpoint holds them) needs the last two.
    _logged_run(root / "her-s1", "her", [5.0, 60.0], 4)
    (root / "her-s1" / "checkpoint.pt").touch()
    assert sweep.resumed_cycles(root / "her-s1") == 2
    assert sweep.seconds_to_go(root / "her-s1", _command("her", 1, 4)) == _with_overhead(300.0)
    # No sibling alike: the run's own cut start on this kind, its trained cycles only.
    _logged_run(root / "hgg+ebp-s0", "hgg", [5.0, 60.0, 70.0, 80.0], 10, prioritization="energy")
    assert sweep.seconds_to_go(root / "hgg+ebp-s0", _command("hgg+ebp", 0, 10)) == _with_overhead(
        10 * 70.0
    )
    # Nothing measured: the dry run's estimate, scaled by how much slower this kind
    # ran the newest run it finished, whatever its settings (her-s6: 1 s a trained cycle).
    hgg = _command("hgg", 0, 5)
    factor = 1.0 / sweep.seconds_per_cycle("FetchPush")
    assert sweep.speed_factor([root], "AVX2") == pytest.approx(factor)
    assert sweep.speed_factor([root], sweep.BENCHMARK_CPU) == 1.0
    assert sweep.seconds_to_go(root / "hgg-s0", hgg) == pytest.approx(
        _with_overhead(sweep.core_hours(hgg) * 3600 * factor)
    )


def test_a_run_with_no_sibling_alike_is_priced_by_one_of_its_method(measured_root):
    root = measured_root
    # No plain HGG run yet, but a finished HGG+EBP one: HGG's matching, not EBP, sets the
    # cycle's cost, so its 20 s warm-up and 300 s cycles price the plain run, not HER's pace.
    _logged_run(root / "hgg+ebp-s1", "hgg", [20.0, 300.0, 300.0], 3, prioritization="energy")
    assert sweep.seconds_to_go(root / "hgg-s1", _command("hgg", 1, 3)) == _with_overhead(620.0)
    # The run's own cycles on this kind come first: 50 s each for the two left.
    _logged_run(root / "hgg-s2", "hgg", [5.0, 50.0], 4)
    (root / "hgg-s2" / "checkpoint.pt").touch()
    assert sweep.seconds_to_go(root / "hgg-s2", _command("hgg", 2, 4)) == _with_overhead(100.0)


def test_the_dry_run_also_prices_the_runs_at_this_machines_pace(measured_root, capsys):
    sweep.main(["--root", str(measured_root), "--methods", "her", "--seeds", "2", "--dry-run",
                "--", "epochs=1", "cycles=10"])  # fmt: skip
    benchmark = sweep.core_hours(_command("her", 2, 10))
    # her-s0, this machine's HER run: 410 s for its 4 cycles, then its trained pace.
    here = _with_overhead(410.0 + 6 * 100.0) / 3600
    assert (
        f"1 runs to go, about {benchmark:.1f} core-hours at the AVX512 benchmark's pace, "
        f"{here:.1f} on this AVX2 machine" in capsys.readouterr().out
    )


def test_a_run_starts_only_if_it_should_end_by_the_deadline(measured_root, monkeypatch, capsys):
    root = measured_root
    long_run, short_run = (
        (root / "her-s7", _command("her", 7, 40)),
        (root / "her-s2", _command("her", 2, 4)),
    )
    now = datetime(2026, 12, 19, 20, 0)
    queue = [long_run, short_run]
    assert sweep.pop_next_fitting(queue, now + timedelta(seconds=1000), now) == short_run
    assert queue == [long_run]  # kept: a measurement that comes later may make it fit
    assert sweep.pop_next_fitting(queue, now + timedelta(seconds=1000), now) is None
    assert sweep.pop_next_fitting(queue, None, now) == long_run

    launched = []

    class Ended:
        returncode = 0

        def __init__(self, command, **_):
            launched.append(command)

        def poll(self):
            return 0

    monkeypatch.setattr(sweep.subprocess, "Popen", Ended)
    monkeypatch.setattr(sweep.time, "sleep", lambda _: None)
    started, failed = sweep.run_local(
        [long_run, short_run], 1, datetime.now() + timedelta(seconds=1000)
    )
    assert (started, failed) == ([root / "her-s2"], [])
    assert [command[-1] for command in launched] == ["cycles=4"]
    assert f"left for later: {root / 'her-s7'} needs about 75 min" in capsys.readouterr().out


def test_runs_still_going_at_stop_at_are_stopped_with_their_checkpoint(measured_root, capsys):
    root = measured_root
    long_run = root / "her-s1"
    _logged_run(long_run, "her", [5.0, 60.0], 4)
    (long_run / "checkpoint.pt").touch()
    endless = [sys.executable, "-c", "import time; time.sleep(600)"]
    queued = (root / "her-s2", _command("her", 2, 4))
    stop_at = datetime.now() + timedelta(seconds=2)
    began = time.monotonic()
    started, failed = sweep.run_local([(long_run, endless), queued], 1, stop_at=stop_at)
    assert time.monotonic() - began < 30
    assert (started, failed) == ([long_run], [])  # stopped is not failed
    out = capsys.readouterr().out
    assert f"stopped at {stop_at:%H:%M}: {long_run}, 2 of its 4 cycles checkpointed" in out
    assert f"left for later: {root / 'her-s2'}" in out  # nothing starts after stop_at


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--engine", "ray"], "local engine only"), (["--dry-run"], "give one of them"),
     (["--stop-at", "tonight"], "--stop-at must be a time like 21:50")],
)  # fmt: skip
def test_stop_at_needs_the_local_engine_a_real_run_and_a_time(extra, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        sweep.main(["--root", str(tmp_path), "--stop-at", "23:59", *extra, "--", "cycles=1"])
    assert message in capsys.readouterr().err


def test_a_sweep_with_no_run_that_fits_its_deadline_starts_none(tmp_path, monkeypatch, capsys):
    def refuse(*_, **__):
        raise AssertionError("a run was started")

    monkeypatch.setattr(sweep.subprocess, "Popen", refuse)
    monkeypatch.setattr(sweep, "RESULTS_DIR", tmp_path / "no-results")
    soon = (datetime.now() + timedelta(minutes=2)).strftime("%Y-%m-%dT%H:%M:%S")
    root = tmp_path / "new-root"
    sweep.main(["--root", str(root), "--methods", "her", "--seeds", "0", "--deadline", soon,
                "--", "epochs=1", "cycles=40"])  # fmt: skip
    assert "left for later" in capsys.readouterr().out
    assert not root.exists()  # no run directory, no figure


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("tonight", "must be a time like 21:50"),
        ("21", "must be a time like 21:50"),
        ("2150", "must be a time like 21:50"),
        ("2026-12-20", "must be a time like 21:50"),
        ("2020-01-01T00:00", "has passed"),
    ],
)
def test_bad_deadlines_are_refused(text, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        sweep.main(["--root", str(tmp_path), "--deadline", text, "--", "cycles=1"])
    assert message in capsys.readouterr().err


def test_deadline_forms():
    now = datetime(2026, 12, 19, 20, 0)
    assert sweep.parse_deadline("21:50", now) == datetime(2026, 12, 19, 21, 50)
    assert sweep.parse_deadline("2026-12-20T01:00", now) == datetime(2026, 12, 20, 1, 0)
    # An offset is read as that instant, in the machine's local time.
    aware = datetime(2026, 12, 20, 1, 0).astimezone()
    assert sweep.parse_deadline(aware.isoformat(), now) == datetime(2026, 12, 20, 1, 0)
    with pytest.raises(ValueError, match="2026-12-20T01:00 for one after midnight"):
        sweep.parse_deadline("01:00", now)


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--engine", "ray"], "local engine only"), (["--dry-run"], "give one of them")],
)
def test_a_deadline_needs_the_local_engine_and_a_real_run(extra, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        sweep.main(["--root", str(tmp_path), *extra, "--deadline", "23:59", "--", "cycles=1"])
    assert message in capsys.readouterr().err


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


STACK_TINY = [
    "epochs=1", "cycles=2", "episodes=2", "eval_episodes=2", "warmup_steps=50",
    "updates_per_episode=1", "batch_size=8", "hidden_size=8", "plots=false",
]  # fmt: skip


def test_stacks_group_a_settings_seeds_and_write_each_seeds_run(tmp_path, capsys):
    """--stack 2 over seeds 0-2 and two values: four stacks ([0, 1] and [2] per value), each
    seed's folder named as a single run's; the sweep's figure reads them."""
    args = ["--root", str(tmp_path), "--methods", "her", "--seeds", "0", "1", "2",
            "--grid", "hgg_c=0,5", "--stack", "2"]  # fmt: skip
    sweep.main([*args, "--dry-run", "--", *STACK_TINY])
    printed = capsys.readouterr().out
    assert "6 runs to go in 4 stacks" in printed
    assert printed.count("seeds=[0,1]") == 2 and printed.count("seeds=[2]") == 2
    sweep.main([*args, "--", *STACK_TINY])
    for value in ("0", "5"):
        for seed in (0, 1, 2):
            run_dir = tmp_path / f"her-hgg_c-{value}-s{seed}"
            saved = yaml.safe_load((run_dir / "config.yaml").read_text())
            assert saved["seed"] == seed and saved["seeds"] == ([2] if seed == 2 else [0, 1])
            assert len(list(csv.DictReader(open(run_dir / "progress.csv")))) == 2
    assert (tmp_path / "success.png").exists()
    # Done: the same command plans nothing.
    sweep.main([*args, "--dry-run", "--", *STACK_TINY])
    assert "0 runs to go" in capsys.readouterr().out


def test_a_checkpointed_run_resumes_in_the_stack_it_ran_in(tmp_path):
    """Seeds 0 and 2 ran as a stack and were cut; seed 1 is new: [0, 2] resumes as it was,
    seed 1 starts a stack of its own."""
    for seed in (0, 2):
        run_dir = tmp_path / f"her-s{seed}"
        run_dir.mkdir()
        (run_dir / "config.yaml").write_text(yaml.safe_dump({"seed": seed, "seeds": [0, 2]}))
        (run_dir / "checkpoint.pt").write_bytes(b"")
    queue = sweep.plan_runs(tmp_path, ["her"], [0, 1, 2], {}, ["epochs=1", "cycles=2"])
    stacks = sweep.stack_runs(queue, 3)
    seeds = sorted(sweep._values(command)["seeds"] for _, command in stacks)
    assert seeds == ["[0,2]", "[1]"]
    (tmp_path / "her-s2" / "checkpoint.pt").unlink()
    (tmp_path / "her-s2" / "config.yaml").unlink()
    queue = sweep.plan_runs(tmp_path, ["her"], [0, 1], {}, ["epochs=1", "cycles=2"])
    with pytest.raises(ValueError, match=r"seeds \[2\] are not in this sweep's unfinished runs"):
        sweep.stack_runs(queue, 3)


def test_a_stack_is_priced_as_its_seeds_times_the_stacked_share(tmp_path, monkeypatch):
    single = sweep.plan_runs(tmp_path, ["her"], [0], {}, ["epochs=1", "cycles=4"])
    ((_, stack_command),) = sweep.stack_runs(
        sweep.plan_runs(tmp_path, ["her"], [0, 1, 2], {}, ["epochs=1", "cycles=4"]), 3
    )
    monkeypatch.setattr(sweep, "stacked_seed_cost", lambda size: 0.5)
    assert sweep.core_hours(stack_command) == pytest.approx(
        3 * 0.5 * sweep.core_hours(single[0][1])
    )
