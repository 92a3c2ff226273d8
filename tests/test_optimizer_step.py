import copy

import pytest
import torch
from ddpg_batches import make_batch, make_loss, varied_batch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DDPGLoss

from torchrl_hgg.cycle import TrainingCycle
from torchrl_hgg.exploration import HERExploration
from torchrl_hgg.loss import HERDDPGLoss
from torchrl_hgg.networks import make_actor_critic
from torchrl_hgg.optimizer_step import DDPGOptimizerStep, UpdateImplementation
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
from torchrl_hgg.testing import make_point_env, point_reward_fn


def make_step(implementation, **loss_kwargs):
    ac, loss = make_loss(**loss_kwargs)
    step = DDPGOptimizerStep(
        loss,
        obs_normalizer=ac.obs_normalizer,
        goal_normalizer=ac.goal_normalizer,
        implementation=implementation,
    )
    return ac, loss, step


@pytest.mark.parametrize("implementation", list(UpdateImplementation))
def test_update_steps_networks_and_polyak_targets(implementation):
    ac, loss, step = make_step(implementation)
    actor_w = ac.actor.module.mlp[0].weight
    critic_w = ac.critic.module.mlp[0].weight
    key = ("module", "mlp", "0", "weight")
    actor_before, critic_before = actor_w.detach().clone(), critic_w.detach().clone()
    losses = step.update(make_batch())
    assert not losses["loss_actor"].requires_grad
    # the modules used to collect data are the ones being optimised
    assert not torch.equal(actor_w, actor_before) and not torch.equal(critic_w, critic_before)
    target_actor = loss.target_actor_network_params.get(key)
    target_critic = loss.target_value_network_params.get(key)
    assert torch.equal(target_actor, actor_before) and torch.equal(target_critic, critic_before)
    step.update_target()
    torch.testing.assert_close(target_actor, 0.95 * actor_before + 0.05 * actor_w.detach())
    torch.testing.assert_close(target_critic, 0.95 * critic_before + 0.05 * critic_w.detach())
    # normaliser statistics are shared, not averaged
    step.update_normalizers(TensorDict(observation=torch.ones(4, 3), desired_goal=torch.ones(4, 2)))
    assert int(ac.obs_normalizer.count) == 4 and int(ac.goal_normalizer.count) == 4
    target_mean = loss.target_actor_network_params.get(("module", "obs_normalizer", "mean"))
    assert torch.equal(target_mean, torch.ones(3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"actor_lr": 0.0}, "actor_lr"),
        ({"critic_lr": -1}, "critic_lr"),
        ({"polyak": 1.0}, "polyak"),
        ({"implementation": "compiled"}, "'compiled'.*'loss_module', 'fused'\\."),
    ],
)
def test_bad_hyperparameters_raise(kwargs, match):
    ac, loss = make_loss()
    with pytest.raises(ValueError, match=match):
        DDPGOptimizerStep(
            loss, obs_normalizer=ac.obs_normalizer, goal_normalizer=ac.goal_normalizer, **kwargs
        )


def test_loss_module_must_be_a_ddpg_loss():
    with pytest.raises(ValueError, match="DDPGLoss"):
        DDPGOptimizerStep(None, obs_normalizer=None, goal_normalizer=None)


def test_fused_update_equals_loss_module_update():
    ref_ac, ref_loss, ref = make_step("loss_module", action_l2=0.5)
    ac, loss, fused = make_step("fused", action_l2=0.5)
    for step in range(8):
        batch = varied_batch(step)
        expected, got = ref.update(batch.clone()), fused.update(batch.clone())
        assert set(got.keys()) == set(expected.keys())
        for key in expected.keys():
            torch.testing.assert_close(got[key], expected[key], atol=1e-6, rtol=1e-6)
        if step == 0:
            # Same gradients, each network's from its own loss only.
            for mine, theirs in zip(
                [*ac.actor.parameters(), *ac.critic.parameters()],
                [*ref_ac.actor.parameters(), *ref_ac.critic.parameters()],
                strict=True,
            ):
                torch.testing.assert_close(mine.grad, theirs.grad, atol=1e-7, rtol=1e-6)
        if step % 3 == 2:
            ref.update_target()
            fused.update_target()
        if step == 4:
            # New statistics reach the targets of both paths.
            data = TensorDict(observation=2 + torch.randn(50, 3), desired_goal=torch.randn(50, 2))
            ref.update_normalizers(data)
            fused.update_normalizers(data)
    expected, got = ref_loss.state_dict(), loss.state_dict()
    assert any(k.startswith("target_actor") for k in got) and got.keys() == expected.keys()
    for key, value in expected.items():
        torch.testing.assert_close(got[key], value, atol=1e-5, rtol=1e-5, msg=key)
    # ...and the targets moved: the comparison is not between untouched copies.
    key = "target_value_network_params.module.mlp.0.weight"
    assert not torch.equal(got[key], make_loss()[1].state_dict()[key])


def test_retired_manual_implementation_runs_the_fused_update():
    """Committed configs record update_implementation=manual, a hand-written backward with
    the fused path's updates bit for bit, removed in issue #42: they must still run."""
    _, _, step = make_step("manual")
    assert step.implementation is UpdateImplementation.FUSED
    assert step.actor_optimizer.param_groups[0]["fused"]


def test_fused_update_reads_loaded_state():
    # A run resumed from a checkpoint loads the loss module's state into a new
    # fused step: its target copies must see the loaded tensors.
    ref_ac, ref_loss, ref = make_step("loss_module")
    for step in range(3):
        ref.update(varied_batch(step))
        ref.update_target()
    ac, loss, fused = make_step("fused")
    loss.load_state_dict(ref_loss.state_dict())
    # Deep copies, as a checkpoint gives: loaded optimiser states share tensors.
    fused.load_state_dict(copy.deepcopy(ref.state_dict()))
    for optimizer in (fused.actor_optimizer, fused.critic_optimizer):
        assert all(group["fused"] for group in optimizer.param_groups)
    for step in range(10, 12):
        batch = varied_batch(step)
        expected, got = ref.update(batch.clone()), fused.update(batch.clone())
        for key in ("loss_actor", "loss_value", "target_value"):
            torch.testing.assert_close(got[key], expected[key], atol=1e-6, rtol=1e-6)
    # ...and the other way round: the loss-module step keeps its per-tensor loop.
    ref.load_state_dict(copy.deepcopy(fused.state_dict()))
    assert not any(group["fused"] for group in ref.actor_optimizer.param_groups)
    state = ref.critic_optimizer.state_dict()["state"]
    assert int(state[0]["step"]) == 5  # 3 + 2 steps, carried over from the saved state


def test_fused_update_needs_a_her_ddpg_loss():
    ac = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
    plain = DDPGLoss(ac.actor, ac.critic, delay_actor=True)
    kwargs = dict(obs_normalizer=ac.obs_normalizer, goal_normalizer=ac.goal_normalizer)
    with pytest.raises(ValueError, match="implementation='loss_module'"):
        DDPGOptimizerStep(plain, implementation="fused", **kwargs)
    step = DDPGOptimizerStep(plain, implementation="loss_module", **kwargs)
    assert step.implementation is UpdateImplementation.LOSS_MODULE


def test_ddpg_her_learns_point_goal():
    # A light protocol keeps this test short (4 updates per episode where the
    # paper runs 20); under it the default goal, 10 full-speed steps away, is not
    # reached in this budget, while goals within ~0.6 of the start exercise the
    # whole backbone.
    task = {"goal_center": (-0.2, 0.0), "spread": 0.15}
    torch.manual_seed(0)
    env = make_point_env(num_envs=10, seed=0, **task)
    test_env = make_point_env(num_envs=100, seed=1, **task)
    # 3x64 instead of 3x256 keeps the test fast on one thread.
    ac = make_actor_critic(2, 2, 2, hidden_sizes=(64, 64, 64))
    step = DDPGOptimizerStep(
        HERDDPGLoss(ac.actor, ac.critic),
        obs_normalizer=ac.obs_normalizer,
        goal_normalizer=ac.goal_normalizer,
    )
    sampler = HERSampler(point_reward_fn())
    buffer = TrajectoryReplayBuffer(sampler=sampler, capacity=10_000, batch_size=256)
    buffer.set_rng(torch.Generator().manual_seed(0))
    explore = TensorDictSequential(ac.actor, HERExploration(ac.actor))
    cycle = TrainingCycle(
        env,
        explore,
        buffer,
        step,
        episodes=10,
        horizon=20,
        updates_per_episode=4,
        warmup_steps=0,
        normalizer_data="rollout",
    )

    def test_success():
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            test = test_env.rollout(20, ac.actor, break_when_any_done=False)
        return float(test["next", "is_success"][:, -1].sum()) / 100

    success = [test_success()]  # the untrained policy
    for iteration in range(120):
        cycle.run()
        if iteration % 10 == 9:
            success.append(test_success())
            if success[-1] >= 0.9:
                break
    assert success[0] < 0.9, success  # it was learnt, not given
    assert success[-1] >= 0.9, success
