"""The experiment program: its two lanes never share a run, and every sweep is one the recipe takes."""

import dataclasses
import importlib.util
import sys
from datetime import datetime, timedelta
from pathlib import Path

import pytest

from recipes.hgg import Config

spec = importlib.util.spec_from_file_location(
    "program", Path(__file__).resolve().parents[1] / "results" / "program.py"
)
program = importlib.util.module_from_spec(spec)
sys.modules["program"] = program  # its dataclasses look their module up while it loads
spec.loader.exec_module(program)


def test_no_run_belongs_to_both_lanes():
    a, b = (set(program.lane_runs(lane)) for lane in ("a", "b"))
    assert a and b and not a & b


def test_every_sweep_sets_only_recipe_keys_and_evaluates_in_place():
    keys = {f.name for f in dataclasses.fields(Config)}
    for lane, sweeps in program.LANES.items():
        for entry in sweeps:
            argv = entry.argv()
            overrides = argv[argv.index("--") + 1 :]
            # "+env_kwargs.maze_map=..." sets an entry of the env_kwargs key.
            named = {o.split("=", 1)[0].lstrip("+").split(".")[0] for o in overrides}
            assert named <= keys, (lane, entry.root)
            # Two lanes fill the two cores: no evaluation worker beside them.
            assert "background_eval=false" in overrides


def test_the_dry_run_plans_every_sweep_without_starting_any(capsys):
    before = {p for p in program.ROOT.joinpath("results").rglob("*") if p.is_dir()}
    assert program.main(["--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.count("lane a, issue #") == len(program.LANES["a"])
    assert out.count("lane b, issue #") == len(program.LANES["b"])
    assert out.count("core-hours") == len(program.LANES["a"]) + len(program.LANES["b"])
    assert {p for p in program.ROOT.joinpath("results").rglob("*") if p.is_dir()} == before


def test_a_bad_deadline_is_refused_before_any_sweep(capsys):
    with pytest.raises(SystemExit):
        program.main(["--lane", "a", "--deadline", "tonight"])
    out, err = capsys.readouterr()
    assert "must be a time like" in err and "lane a" not in out


def test_a_lane_whose_deadline_has_come_starts_no_sweep(capsys):
    soon = (datetime.now() + timedelta(seconds=30)).strftime("%Y-%m-%dT%H:%M:%S")
    assert program.main(["--lane", "a", "--deadline", soon]) == 0
    out = capsys.readouterr().out
    assert "lane a: the deadline" in out and "has come" in out and "issue #" not in out


def test_a_sweep_longer_than_a_session_is_stopped_at_the_deadline_not_held_back(monkeypatch):
    calls = []
    monkeypatch.setattr(program.sweep, "main", calls.append)
    deadline = datetime.now() + timedelta(hours=1)
    assert program.main(["--lane", "a", "--deadline", deadline.strftime("%Y-%m-%dT%H:%M:%S")]) == 0
    spans = [entry.spans_sessions for entry in program.LANES["a"]]
    assert any(spans) and len(calls) == len(spans)
    for argv, spanning in zip(calls, spans, strict=True):
        option = "--stop-at" if spanning else "--deadline"
        assert argv[argv.index(option) + 1] == deadline.isoformat(timespec="seconds")
        assert ("--deadline" in argv) != ("--stop-at" in argv)
        # Checkpointed after every cycle, a stopped run loses at most one.
        assert not spanning or "checkpoint_every=1" in argv
