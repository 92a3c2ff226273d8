"""Plots and tables over seeds: grouping by method, median and 20-80% band."""

import csv
import warnings

import numpy as np
import pytest
import yaml

from recipes import plot


def fake_run(root, name, method, prioritization, success, episodes_per_cycle=500):
    run = root / name
    run.mkdir()
    (run / "config.yaml").write_text(
        yaml.safe_dump({"method": method, "prioritization": prioritization})
    )
    with open(run / "progress.csv", "w", newline="") as f:
        writer = csv.DictWriter(
            f, fieldnames=["episode", "test_success", "cycle_time_s", "goal_distance"]
        )
        writer.writeheader()
        for i, value in enumerate(success):
            writer.writerow(
                {
                    "episode": episodes_per_cycle * (i + 1),
                    "test_success": value,
                    "cycle_time_s": 10 + i,
                    "goal_distance": 0.3,
                }
            )
    return run


def test_curves_group_by_method_and_table_reports_median_band(tmp_path):
    runs = [
        fake_run(tmp_path, f"hgg{seed}", "hgg", "energy", [0.0, 0.1 * seed, 0.2 * seed])
        for seed in range(5)
    ]
    runs.append(fake_run(tmp_path, "her0", "her", "none", [0.0, 0.0, 0.0]))
    curves = plot.curves_by_method(runs)
    assert set(curves) == {"HGG+EBP", "HER"}
    episodes, values = curves["HGG+EBP"]
    assert episodes.tolist() == [500, 1000, 1500] and values.shape == (5, 3)
    table = plot.success_table(runs, [1000, 1500, 2000])
    row = next(line for line in table.splitlines() if line.startswith("| HGG+EBP"))
    low, median, high = np.percentile([0.0, 0.2, 0.4, 0.6, 0.8], [20, 50, 80])
    assert f"{median:.2f} [{low:.2f}, {high:.2f}]" in row and "n/a" in row
    plot.plot_curves(runs, tmp_path / "success.png")
    plot.plot_goals(runs[0], tmp_path / "goals.png")  # no proposals.csv: the distance panel only
    assert (tmp_path / "success.png").stat().st_size > 0 and (
        tmp_path / "goals.png"
    ).stat().st_size > 0


def test_a_seed_in_flight_cuts_its_curve_with_a_warning(tmp_path):
    done = fake_run(tmp_path, "hgg0", "hgg", "none", [0.1, 0.2, 0.3])
    in_flight = fake_run(tmp_path, "hgg1", "hgg", "none", [0.5])
    with pytest.warns(UserWarning, match=r"HGG: cut to 500 episodes, where .*hgg1 ends"):
        episodes, values = plot.curves_by_method([done, in_flight])["HGG"]
    assert episodes.tolist() == [500] and values.tolist() == [[0.1], [0.5]]


def test_command_line_says_where_a_curve_is_cut(tmp_path, capsys):
    done = fake_run(tmp_path, "hgg0", "hgg", "none", [0.1, 0.6])
    in_flight = fake_run(tmp_path, "hgg1", "hgg", "none", [0.5])
    plot.main(["reach", str(done), str(in_flight)])
    out, err = capsys.readouterr()
    assert err.startswith("plot.py: warning: HGG: cut to 500 episodes") and "| HGG | 2 |" in out


def test_a_curve_whose_seeds_differ_in_a_setting_warns(tmp_path):
    runs = [fake_run(tmp_path, f"hgg{c}", "hgg", "none", [0.1, 0.2]) for c in (1, 5)]
    for run, c in zip(runs, (1, 5), strict=True):
        (run / "config.yaml").write_text(
            yaml.safe_dump({"method": "hgg", "prioritization": "none", "hgg_c": c, "seed": c})
        )
    with pytest.warns(UserWarning, match="HGG: its seeds differ in hgg_c.*--label-keys hgg_c"):
        plot.curves_by_method(runs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # split by it (and the seed left out): no warning
        assert set(plot.curves_by_method(runs, label_keys=("hgg_c",))) == {
            "HGG hgg_c=1",
            "HGG hgg_c=5",
        }


def test_seeds_logging_other_episode_counts_are_refused(tmp_path):
    # K = 25 against K = 100 per cycle: pairing them cycle by cycle would misplace one.
    short = fake_run(tmp_path, "k25", "hgg", "none", [0.1, 0.2], episodes_per_cycle=25)
    long = fake_run(tmp_path, "k100", "hgg", "none", [0.1, 0.2], episodes_per_cycle=100)
    with pytest.raises(
        ValueError, match=r"k100 logs episodes \[100, 200\].*split them with --label-keys"
    ):
        plot.curves_by_method([short, long])
    with pytest.raises(ValueError, match="must share their episode counts"):
        plot.success_table([short, long], [100])


def test_success_curves_span_the_whole_rate_range(tmp_path, monkeypatch):
    runs = [fake_run(tmp_path, "her0", "her", "none", [0.0, 0.0, 0.0])]
    figures = []
    monkeypatch.setattr(plot.plt, "close", figures.append)
    plot.plot_curves(runs, tmp_path / "success.png")
    plot.plot_curves(runs, tmp_path / "distance.png", column="goal_distance")
    (success_axes,), (distance_axes,) = (figure.axes for figure in figures)
    # All-zero success reads as failure on [0, 1], not as a line in a +-0.05 window.
    assert success_axes.get_ylim() == pytest.approx((-0.02, 1.02))
    assert distance_axes.get_ylim() != pytest.approx((-0.02, 1.02))


def test_missing_column_names_the_run_and_its_columns(tmp_path):
    run = fake_run(tmp_path, "hgg0", "hgg", "none", [0.0, 0.5])
    with pytest.raises(ValueError, match=r"hgg0/progress.csv has no column 'test_goal_distance'"):
        plot.success_table([run], [500], column="test_goal_distance")


def test_label_keys_split_runs_by_setting(tmp_path):
    runs = []
    for seed, data in enumerate(["rollout", "sampled"]):
        run = fake_run(tmp_path, f"hgg{seed}", "hgg", "energy", [0.0, 0.1 * seed])
        config = yaml.safe_load((run / "config.yaml").read_text())
        (run / "config.yaml").write_text(yaml.safe_dump({**config, "normalizer_data": data}))
        runs.append(run)
    curves = plot.curves_by_method(runs, label_keys=["normalizer_data"])
    assert set(curves) == {"HGG+EBP normalizer_data=rollout", "HGG+EBP normalizer_data=sampled"}
    assert curves["HGG+EBP normalizer_data=sampled"][1].tolist() == [[0.0, 0.1]]
    with pytest.raises(ValueError, match="has no key 'rollout_batch'"):
        plot.curves_by_method(runs, label_keys=["rollout_batch"])


def test_rows_of_a_swept_value_come_in_numeric_order(tmp_path):
    runs = []
    for value in (20.0, 2.5, 10.0, 1.0):
        run = fake_run(tmp_path, f"hgg_L-{value}", "hgg", "energy", [value / 100])
        config = yaml.safe_load((run / "config.yaml").read_text())
        (run / "config.yaml").write_text(yaml.safe_dump({**config, "hgg_L": value}))
        runs.append(run)
    rows = plot.success_table(runs, at=[500], label_keys=["hgg_L"]).splitlines()[2:]
    # Each row's success is its L over 100, so the values prove which run is where.
    assert [row.split(" | ")[2] for row in rows] == [
        "0.01 [0.01, 0.01]",
        "0.03 [0.03, 0.03]",
        "0.10 [0.10, 0.10]",
        "0.20 [0.20, 0.20]",
    ]
    assert [row.split(" | ")[0] for row in rows] == [
        f"| HGG+EBP hgg_L={value}" for value in (1.0, 2.5, 10.0, 20.0)
    ]


def test_reach_table_reports_first_episode_at_threshold_per_seed(tmp_path):
    runs = [
        fake_run(tmp_path, "hgg0", "hgg", "energy", [0.0, 0.6, 0.4]),
        fake_run(tmp_path, "hgg1", "hgg", "energy", [0.5, 0.7, 0.9]),
        fake_run(tmp_path, "hgg2", "hgg", "energy", [0.0, 0.1, 0.2]),
        fake_run(tmp_path, "her0", "her", "none", [0.0, 0.0, 0.0]),
    ]
    table = plot.reach_table(runs, threshold=0.5).splitlines()
    assert "| HGG+EBP | 3 | 1000, 500, >1500 | 1000 |" in table
    assert "| HER | 1 | >1500 | >1500 |" in table
    assert "| HGG+EBP | 3 | 1000, 1000, >1500 | 1000 |" in plot.reach_table(runs, 0.6).splitlines()
    with pytest.raises(ValueError, match=r"threshold must be in \(0, 1\], got 1.5"):
        plot.reach_table(runs, threshold=1.5)


def test_summary_puts_each_task_and_method_on_a_row(tmp_path):
    runs = [
        fake_run(tmp_path, "push-hgg0", "hgg", "energy", [0.0, 0.6, 0.8]),
        fake_run(tmp_path, "push-hgg1", "hgg", "energy", [0.0, 0.2, 0.5]),
        fake_run(tmp_path, "push-her0", "her", "energy", [0.0, 0.0, 0.1]),
        fake_run(tmp_path, "reach-hgg0", "hgg", "none", [0.5, 1.0]),
    ]
    config = yaml.safe_load((runs[3] / "config.yaml").read_text())
    config.update(task="HandReach", distribution="standard")
    (runs[3] / "config.yaml").write_text(yaml.safe_dump(config))
    table = plot.summary_table(runs).splitlines()
    low, median, high = np.percentile([0.5, 0.8], [20, 50, 80])
    assert table[2:] == [
        "| FetchPush-interval | HER+EBP | 1 | 1500 | 0.10 [0.10, 0.10] | >1500 |",
        f"| FetchPush-interval | HGG+EBP | 2 | 1500 | {median:.2f} [{low:.2f}, {high:.2f}] | 1250 |",
        "| HandReach-standard | HGG | 1 | 1000 | 1.00 [1.00, 1.00] | 500 |",
    ]
    with pytest.raises(ValueError, match=r"threshold must be in \(0, 1\], got 0"):
        plot.summary_table(runs, threshold=0)


def test_goal_plot_draws_the_wall_of_an_obstacle_task(tmp_path):
    run = fake_run(tmp_path, "hgg0", "hgg", "energy", [0.0, 0.5])
    assert plot.obstacle_boxes(run).shape == (0, 2, 3)
    config = yaml.safe_load((run / "config.yaml").read_text())
    config.update(task="FetchPush", distribution="obstacle")
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    boxes = plot.obstacle_boxes(run)
    assert boxes.shape == (1, 2, 3)
    assert boxes[0, 1, 0] - boxes[0, 0, 0] == pytest.approx(0.3)  # the wall is 0.3 long in x
    with open(run / "proposals.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["cycle", "env", "goal_0", "goal_1", "goal_2", "target_0", "target_1", "target_2"]
        )
        writer.writerow([0, 0, 1.2, 0.7, 0.42, 1.2, 0.9, 0.42])
    plot.plot_goals(run, tmp_path / "goals.png")
    assert (tmp_path / "goals.png").stat().st_size > 0


def test_mean_table_averages_each_seed_over_its_cycles(tmp_path):
    runs = [
        fake_run(tmp_path, f"hgg{s}", "hgg", "energy", [0.0, 0.2 * s, 0.4 * s]) for s in range(3)
    ]
    table = plot.mean_table(runs)
    row = next(line for line in table.splitlines() if line.startswith("| HGG+EBP"))
    assert "0.00 / 0.20 / 0.40" in row and "0.20 [0.20]" in row
    # Read as running totals (0, 0.2 s, 0.4 s): the cycles added 0, 0.2 s and 0.2 s.
    per_cycle = plot.mean_table(runs, per_cycle=True)
    row = next(line for line in per_cycle.splitlines() if line.startswith("| HGG+EBP"))
    assert "0.00 / 0.13 / 0.27" in row


def test_command_line_names_a_missing_column_in_one_line(tmp_path, capsys):
    run = fake_run(tmp_path, "hgg0", "hgg", "none", [0.0, 0.5])
    with pytest.raises(SystemExit) as exit_info:
        plot.main(["table", str(run), "--column", "nope"])
    assert exit_info.value.code == 2
    assert "has no column 'nope'" in capsys.readouterr().err


def write_proposals(run, rows):
    goal_dim = (len(rows[0]) - 2) // 2
    fields = [f"goal_{d}" for d in range(goal_dim)] + [f"target_{d}" for d in range(goal_dim)]
    with open(run / "proposals.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["cycle", "env", *fields])
        writer.writerows(rows)


def number_cycles(run):
    """Adds the recipe's cycle column to a fake run's progress.csv."""
    with open(run / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    with open(run / "progress.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["cycle", *rows[0]])
        writer.writeheader()
        writer.writerows({"cycle": i, **row} for i, row in enumerate(rows))


def rotated_about_z(angle):
    return [np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]


def as_egg_rotate_run(run):
    config = yaml.safe_load((run / "config.yaml").read_text())
    config.update(task="HandManipulateEggRotate", distribution="interval")
    (run / "config.yaml").write_text(yaml.safe_dump(config))


def test_proposal_distances_use_the_rotation_angle_for_hand_rotate_tasks(tmp_path):
    run = fake_run(tmp_path, "hgg0", "hgg", "energy", [0.0, 0.5])
    as_egg_rotate_run(run)
    # Cycle 0: goals 0.6 and 0.2 rad about z from their targets; cycle 1: on them.
    write_proposals(
        run,
        [
            [0, 0, *rotated_about_z(0.6), *rotated_about_z(0.0)],
            [0, 1, *rotated_about_z(1.0), *rotated_about_z(0.8)],
            [1, 0, *rotated_about_z(0.3), *rotated_about_z(0.3)],
        ],
    )
    number_cycles(run)
    episodes, distances = plot.proposal_distances(run)
    assert list(episodes) == [500, 1000]
    np.testing.assert_allclose(distances, [0.4, 0.0], atol=1e-6)  # not the quaternions' l2
    plot.plot_goal_distance([run], tmp_path / "distance.png")
    plot.plot_goals(run, tmp_path / "goals.png")
    assert (tmp_path / "distance.png").stat().st_size > 0 and (tmp_path / "goals.png").exists()


def test_goal_distance_command_prints_the_angles_at_the_asked_episodes(tmp_path, capsys):
    runs = []
    for seed, late in enumerate([0.1, 0.3, 0.5]):
        run = fake_run(tmp_path, f"hgg{seed}", "hgg", "none", [0.0, 0.5])
        as_egg_rotate_run(run)
        write_proposals(
            run,
            [
                [0, 0, *rotated_about_z(1.0), *rotated_about_z(0.0)],
                [1, 0, *rotated_about_z(late), *rotated_about_z(0.0)],
            ],
        )
        number_cycles(run)
        runs.append(run)
    plot.main(
        [
            "goal-distance",
            *map(str, runs),
            "--out",
            str(tmp_path / "d.png"),
            "--at",
            "500",
            "1000",
            "1500",
        ]
    )
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| HGG"))
    low, median, high = np.percentile([0.1, 0.3, 0.5], [20, 50, 80])
    assert row == f"| HGG | 3 | 1.00 [1.00, 1.00] | {median:.2f} [{low:.2f}, {high:.2f}] | n/a |"


def test_goal_plot_adds_a_height_view_for_goals_off_the_table(tmp_path, monkeypatch):
    run = fake_run(tmp_path, "hgg0", "hgg", "energy", [0.0, 0.5])
    number_cycles(run)
    write_proposals(
        run,
        [[0, 0, 1.3, 0.6, 0.42, 1.3, 0.9, 0.87], [1, 0, 1.3, 0.9, 0.60, 1.3, 0.9, 0.87]],
    )
    panels = []
    original = plot.plt.subplots

    def counting_subplots(rows, columns, **kwargs):
        panels.append(columns)
        return original(rows, columns, **kwargs)

    monkeypatch.setattr(plot.plt, "subplots", counting_subplots)
    plot.plot_goals(run, tmp_path / "goals.png")
    assert panels == [3]
    episodes, distances = plot.proposal_distances(run)
    np.testing.assert_allclose(distances, [np.hypot(0.3, 0.45), 0.27])


def test_goal_distance_command_needs_proposals(tmp_path, capsys):
    run = fake_run(tmp_path, "her0", "her", "none", [0.0])
    with pytest.raises(SystemExit):
        plot.main(["goal-distance", str(run)])
    assert f"no proposals.csv in: {run}" in capsys.readouterr().err
