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
            assert {o.split("=", 1)[0] for o in overrides} <= keys, (lane, entry.root)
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
