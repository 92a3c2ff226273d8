"""What ``import torchrl_hgg`` loads, and what the installed package holds."""

import subprocess
import sys
from pathlib import Path

import pytest
import setuptools

from torchrl_hgg import make_goal_env, make_reward_fn

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str) -> str:
    # A fresh interpreter: this one has imported the simulators already.
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_import_loads_no_simulator_until_an_env_is_made():
    printed = run_python(
        "import sys, torchrl_hgg\n"
        "heavy = ('gymnasium_robotics', 'torchrl_hgg.envs.fetch', 'torchrl_hgg.envs.hand')\n"
        "print(*[name in sys.modules for name in heavy])\n"
        "torchrl_hgg.task_spec('FetchPush', 'obstacle')\n"
        "print('gymnasium_robotics' in sys.modules)\n"
        "env = torchrl_hgg.make_env('FetchReach', 'interval', seed=0)\n"
        "print('gymnasium_robotics' in sys.modules, tuple(env.reset()['desired_goal'].shape))\n"
    )
    assert printed.splitlines() == ["False False False", "False", "True (3,)"]


def test_gymnasium_robotics_ids_need_no_import_of_it():
    printed = run_python(
        "import torch\n"
        "from torchrl_hgg import make_goal_env, make_reward_fn\n"
        "reward_fn = make_reward_fn('FetchReach-v4')\n"
        "print(reward_fn(torch.zeros(2, 3), torch.ones(2, 3)).tolist())\n"
        "print(tuple(make_goal_env('PointMaze_UMaze-v3', seed=0).reset()['desired_goal'].shape))\n"
    )
    assert printed.splitlines() == ["[-1.0, -1.0]", "(2,)"]


@pytest.mark.parametrize("make", [make_goal_env, make_reward_fn])
def test_an_unknown_id_raises_naming_it(make):
    with pytest.raises(ValueError, match="Unknown env id 'FetchReech-v4'"):
        make("FetchReech-v4")


def test_the_package_holds_torchrl_hgg_only():
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    find = config["tool"]["setuptools"]["packages"]["find"]
    # setuptools' own reading of this table: namespace packages unless told otherwise.
    finder = (
        setuptools.find_namespace_packages
        if find.get("namespaces", True)
        else setuptools.find_packages
    )
    packages = finder(
        where=str(ROOT / find.get("where", ["."])[0]),
        include=find.get("include", ["*"]),
        exclude=find.get("exclude", []),
    )
    assert "torchrl_hgg.envs" in packages
    assert {name.split(".")[0] for name in packages} == {"torchrl_hgg"}
