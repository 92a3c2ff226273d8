"""The README's examples ("Using HGG in your own pipeline", "Bring your own env") run as written."""

import contextlib
import io
import re
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import DoubleToFloat, EnvBase, GymEnv, SerialEnv, StepCounter, TransformedEnv

from torchrl_hgg import make_reward_fn

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def section_code(heading: str) -> str:
    section = README.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, f"expected one python block under {heading!r}"
    return blocks[0]


def test_pipeline_example_runs_and_prints_what_it_says():
    code = section_code("Using HGG in your own pipeline")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, "README.md", "exec"), {})
    expected = code.strip().splitlines()[-1].split("# ", 1)[1]
    assert printed.getvalue().strip().splitlines()[-1] == expected


class HandWrittenGoalEnv(EnvBase):
    """A batched point-reaching env written directly on TorchRL's ``EnvBase``, as a user would:
    {0, 1} reward, success flag, 20-step episodes truncated by a ``StepCounter``."""

    def __init__(self, num_envs=3, seed=0):
        super().__init__(batch_size=[num_envs])
        shape = (num_envs, 2)
        self.observation_spec = Composite(
            observation=Unbounded(shape), achieved_goal=Unbounded(shape),
            desired_goal=Unbounded(shape), is_success=Unbounded((num_envs, 1)), shape=[num_envs],
        )  # fmt: skip
        self.action_spec = Bounded(-1.0, 1.0, shape)
        self.reward_spec = Unbounded((num_envs, 1))
        self._generator = torch.Generator().manual_seed(seed)

    @staticmethod
    def reward(achieved_goal, desired_goal):
        return ((achieved_goal - desired_goal).norm(dim=-1) <= 0.1).float()

    def _reset(self, tensordict):
        n = self.batch_size[0]
        self._position = torch.zeros(n, 2)
        self._goal = torch.rand(n, 2, generator=self._generator) - 0.5
        return self._observe(torch.zeros(n, 1))

    def _observe(self, success):
        return TensorDict(
            observation=self._position.clone(), achieved_goal=self._position.clone(),
            desired_goal=self._goal.clone(), is_success=success, batch_size=self.batch_size,
        )  # fmt: skip

    def _step(self, tensordict):
        self._position = (self._position + 0.1 * tensordict["action"]).clamp(-1, 1)
        reward = self.reward(self._position, self._goal).unsqueeze(-1)
        out = self._observe(reward.clone())
        out.set("reward", reward)
        out.set("done", torch.zeros(*self.batch_size, 1, dtype=torch.bool))
        return out

    def _set_seed(self, seed):
        self._generator.manual_seed(seed)


def bring_your_own_env():
    """The README's "Bring your own env" block, run on its PointMaze; its function is returned."""
    code = section_code("Bring your own env")
    printed = io.StringIO()
    namespace = {}
    with contextlib.redirect_stdout(printed):
        exec(compile(code, "README.md", "exec"), namespace)
    expected = code.strip().splitlines()[-1].split("# ", 1)[1]
    assert printed.getvalue().strip().splitlines()[-1] == expected
    return namespace["train_hgg"]


def test_bring_your_own_env_runs_on_pointmaze_fetchpush_and_a_hand_written_env():
    train_hgg = bring_your_own_env()
    fetch = SerialEnv(2, lambda: TransformedEnv(GymEnv("FetchPush-v4"), DoubleToFloat()))
    pool_size, updates = train_hgg(fetch, make_reward_fn("FetchPush-v4"), horizon=50)
    assert updates == 15 and pool_size <= 4  # FetchPush's pool keeps episodes that moved the object
    hand_written = TransformedEnv(HandWrittenGoalEnv(), StepCounter(max_steps=20))
    pool_size, updates = train_hgg(hand_written, HandWrittenGoalEnv.reward, horizon=20,
                                   schedule="cycle")  # fmt: skip
    assert (pool_size, updates) == (6, 2 * 3 * 5)  # 2 cycles of 3 episodes, warm from the first
