import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DDPGLoss

from torchrl_hgg.agent import (
    DDPGHERUpdater,
    HERDDPGLoss,
    HERExploration,
    UpdateImplementation,
    make_actor_critic,
)
from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
from torchrl_hgg.testing import make_point_env, point_reward_fn

LOW, HIGH = torch.tensor([0.0, -2.0]), torch.tensor([2.0, 1.0])


def make_batch(n=16, obs_dim=3, goal_dim=2, reward=None, seed=0):
    gen = torch.Generator().manual_seed(seed)
    action = LOW + (HIGH - LOW) * torch.rand(n, 2, generator=gen)
    flags = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim, generator=gen),
            "desired_goal": torch.randn(n, goal_dim, generator=gen),
            "action": action,
            "next": {
                "observation": torch.randn(n, obs_dim, generator=gen),
                "desired_goal": torch.randn(n, goal_dim, generator=gen),
                "reward": -torch.ones(n, 1) if reward is None else reward,
                "done": flags.clone(),
                "terminated": flags.clone(),
            },
        },
        batch_size=[n],
    )


def make_agent(**loss_kwargs):
    torch.manual_seed(0)
    ac = make_actor_critic(3, 2, 2, action_low=LOW, action_high=HIGH, hidden_sizes=(32, 32))
    loss = HERDDPGLoss(ac.actor, ac.critic, action_low=LOW, action_high=HIGH, **loss_kwargs)
    return ac, loss


def test_actor_critic_interface():
    ac = make_actor_critic(3, 2, 2, action_low=LOW, action_high=HIGH, hidden_sizes=(16,))
    assert ac.actor.in_keys == ["observation", "desired_goal"]
    assert ac.actor.out_keys == ["action"]
    assert ac.critic.in_keys == ["observation", "desired_goal", "action"]
    assert ac.critic.out_keys == ["state_action_value"]
    assert ac.actor.module.obs_normalizer is ac.critic.module.obs_normalizer is ac.obs_normalizer
    assert ac.actor.module.goal_normalizer is ac.critic.module.goal_normalizer
    td = make_batch(256).exclude("action")
    td["observation"] *= 100  # raw, unnormalised inputs are fine
    action = ac.actor(td)["action"]
    assert ((action >= LOW) & (action <= HIGH)).all()
    assert ac.critic(td)["state_action_value"].shape == (256, 1)
    # inputs: normalised observation and goal, and (critic) the action rescaled to [-1, 1]
    inputs = torch.cat(
        [ac.obs_normalizer(td["observation"]), ac.goal_normalizer(td["desired_goal"])], -1
    )
    mid, half = (HIGH + LOW) / 2, (HIGH - LOW) / 2
    torch.testing.assert_close(action, mid + half * torch.tanh(ac.actor.module.mlp(inputs)))
    critic_inputs = torch.cat([inputs, (action - mid) / half], -1)
    torch.testing.assert_close(td["state_action_value"], ac.critic.module.mlp(critic_inputs))
    state = ac.actor.state_dict()
    assert any("obs_normalizer.mean" in k for k in state)
    default = make_actor_critic(25, 3, 4)
    hidden = [m.out_features for m in default.actor.module.mlp if isinstance(m, torch.nn.Linear)]
    assert hidden == [256, 256, 256, 4]


def test_loss_is_ddpg_plus_l2_with_target_actor_and_critic():
    ac, loss = make_agent()
    # The target nets are the networks as they were when the loss was built...
    target_actor, target_critic = copy.deepcopy(ac.actor), copy.deepcopy(ac.critic)
    for net in (target_actor, target_critic):
        net.module.obs_normalizer = ac.obs_normalizer
        net.module.goal_normalizer = ac.goal_normalizer
    with torch.no_grad():
        for p in list(ac.actor.parameters()) + list(ac.critic.parameters()):
            p.add_(0.1 * torch.randn_like(p))
    # ... and read the current normaliser statistics, updated after it was built.
    ac.obs_normalizer.update(3 + torch.randn(100, 3))
    ac.goal_normalizer.update(-2 + 0.5 * torch.randn(100, 2))
    batch = make_batch(reward=-torch.randint(0, 2, (16, 1)).float())
    out = loss(batch.clone())
    with torch.no_grad():
        nxt = batch["next"].clone()
        next_q = target_critic(target_actor(nxt))["state_action_value"]
        target = (batch["next", "reward"] + 0.98 * next_q).clamp(-50.0, 0.0).squeeze(-1)
        q = ac.critic(batch.clone())["state_action_value"].squeeze(-1)
        pi = ac.actor(batch.clone().exclude("action"))
        q_pi = ac.critic(pi)["state_action_value"].squeeze(-1)
        pre_scale = (pi["action"] - (HIGH + LOW) / 2) / ((HIGH - LOW) / 2)
        l2 = pre_scale.square().mean()
    torch.testing.assert_close(out["target_value"], target)
    torch.testing.assert_close(out["loss_value"], (q - target).square().mean())
    torch.testing.assert_close(out["action_penalty"], l2)
    torch.testing.assert_close(out["loss_actor"], -q_pi.mean() + 1.0 * l2)
    # the penalty weight enters linearly
    _, loss3 = make_agent(action_l2=3.0)
    _, loss0 = make_agent(action_l2=0.0)
    a3, a0 = loss3(batch.clone())["loss_actor"], loss0(batch.clone())["loss_actor"]
    torch.testing.assert_close(a3 - a0, 3.0 * loss0(batch.clone())["action_penalty"])


@pytest.mark.parametrize("clip_return", [True, False])
def test_target_return_clipping(clip_return):
    ac, loss = make_agent(clip_return=clip_return)
    reward = torch.tensor([[10.0], [-100.0], [-1.0], [0.0]])
    batch = make_batch(4, reward=reward)
    target = loss(batch.clone())["target_value"]
    with torch.no_grad():
        nxt = batch["next"].clone()
        raw = (reward + 0.98 * ac.critic(ac.actor(nxt))["state_action_value"]).squeeze(-1)
    if clip_return:
        assert target[0] == 0.0 and target[1] == pytest.approx(-1 / (1 - 0.98))
        torch.testing.assert_close(target, raw.clamp(-50.0, 0.0))
    else:
        torch.testing.assert_close(target, raw)
        assert target[0] > 0 and target[1] < -50


@pytest.mark.parametrize("implementation", list(UpdateImplementation))
def test_update_steps_networks_and_polyak_targets(implementation):
    ac, loss = make_agent()
    updater = DDPGHERUpdater(
        loss,
        obs_normalizer=ac.obs_normalizer,
        goal_normalizer=ac.goal_normalizer,
        implementation=implementation,
    )
    actor_w = ac.actor.module.mlp[0].weight
    critic_w = ac.critic.module.mlp[0].weight
    key = ("module", "mlp", "0", "weight")
    actor_before, critic_before = actor_w.detach().clone(), critic_w.detach().clone()
    losses = updater.update(make_batch())
    assert not losses["loss_actor"].requires_grad
    # the modules used to collect data are the ones being optimised
    assert not torch.equal(actor_w, actor_before) and not torch.equal(critic_w, critic_before)
    target_actor = loss.target_actor_network_params.get(key)
    target_critic = loss.target_value_network_params.get(key)
    assert torch.equal(target_actor, actor_before) and torch.equal(target_critic, critic_before)
    updater.update_target()
    torch.testing.assert_close(target_actor, 0.95 * actor_before + 0.05 * actor_w.detach())
    torch.testing.assert_close(target_critic, 0.95 * critic_before + 0.05 * critic_w.detach())
    # normaliser statistics are shared, not averaged
    updater.update_normalizers(
        TensorDict(observation=torch.ones(4, 3), desired_goal=torch.ones(4, 2))
    )
    assert int(ac.obs_normalizer.count) == 4 and int(ac.goal_normalizer.count) == 4
    target_mean = loss.target_actor_network_params.get(("module", "obs_normalizer", "mean"))
    assert torch.equal(target_mean, torch.ones(3))


def test_exploration_per_env():
    torch.manual_seed(0)
    n = 20000
    explore = HERExploration(action_low=LOW, action_high=HIGH, noise_std=0.0, random_eps=0.3)
    mid = (LOW + HIGH) / 2
    action = explore(TensorDict(action=mid.expand(n, 2).clone(), batch_size=[n]))["action"]
    random_rows = (action != mid).any(-1)
    assert ((action != mid).all(-1) == random_rows).all()  # a whole env's action at once
    assert abs(random_rows.float().mean().item() - 0.3) < 0.015
    assert ((action >= LOW) & (action <= HIGH)).all()
    torch.testing.assert_close(action[random_rows].mean(0), mid, atol=0.05, rtol=0)
    noisy = HERExploration(action_low=LOW, action_high=HIGH, noise_std=0.2, random_eps=0.0)
    action = noisy(TensorDict(action=mid.expand(n, 2).clone(), batch_size=[n]))["action"]
    torch.testing.assert_close(action.std(0), 0.2 * (HIGH - LOW) / 2, atol=0.01, rtol=0)
    at_edge = noisy(TensorDict(action=HIGH.expand(n, 2).clone(), batch_size=[n]))["action"]
    assert (at_edge <= HIGH).all() and (at_edge == HIGH).float().mean() > 0.4  # clipped
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        kept = explore(TensorDict(action=mid.expand(8, 2).clone(), batch_size=[8]))["action"]
    assert (kept == mid).all()


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda ac: HERDDPGLoss(ac.actor, ac.critic, gamma=1.0), "gamma"),
        (lambda ac: HERDDPGLoss(ac.actor, ac.critic, action_l2=-1.0), "action_l2"),
        (lambda ac: HERDDPGLoss(ac.actor, ac.critic, loss_function="huber"), "'huber'"),
        (lambda ac: HERDDPGLoss(ac.actor, ac.critic, action_low=1.0, action_high=1.0), "exceed"),
        (lambda ac: HERExploration(random_eps=1.5), "random_eps"),
        (lambda ac: HERExploration(noise_std=-0.1), "noise_std"),
        (lambda ac: make_actor_critic(0, 2, 2), "obs_dim"),
        (lambda ac: make_actor_critic(3, 2, 2, action_low=[0, 0, 0]), "action_dim=2"),
        (lambda ac: make_actor_critic(3, 2, 2, norm_eps=0), "eps"),
        (lambda ac: DDPGHERUpdater(None, obs_normalizer=None, goal_normalizer=None), "DDPGLoss"),
    ],
)
def test_bad_hyperparameters_raise(make, match):
    ac = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match=match):
        make(ac)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"actor_lr": 0.0}, "actor_lr"),
        ({"critic_lr": -1}, "critic_lr"),
        ({"polyak": 1.0}, "polyak"),
        ({"implementation": "compiled"}, "'compiled'.*'loss_module', 'fused'"),
    ],
)
def test_bad_updater_hyperparameters_raise(kwargs, match):
    ac, loss = make_agent()
    with pytest.raises(ValueError, match=match):
        DDPGHERUpdater(
            loss, obs_normalizer=ac.obs_normalizer, goal_normalizer=ac.goal_normalizer, **kwargs
        )


def make_updater(implementation, **loss_kwargs):
    ac, loss = make_agent(**loss_kwargs)
    updater = DDPGHERUpdater(
        loss,
        obs_normalizer=ac.obs_normalizer,
        goal_normalizer=ac.goal_normalizer,
        implementation=implementation,
    )
    return ac, loss, updater


def varied_batch(seed):
    # Rewards beyond both return bounds (clipping matters), terminal rows (the
    # bootstrap is masked), and goals tagged by the batch seed.
    gen = torch.Generator().manual_seed(seed)
    batch = make_batch(32, seed=seed, reward=torch.randint(-120, 20, (32, 1), generator=gen) / 2)
    batch["next", "terminated"] = torch.rand(32, 1, generator=gen) < 0.25
    batch["desired_goal"][:, 0] = seed
    batch["next", "desired_goal"][:, 0] = seed
    return batch


def test_fused_update_equals_loss_module_update():
    ref_ac, ref_loss, ref = make_updater("loss_module", action_l2=0.5)
    ac, loss, fused = make_updater("fused", action_l2=0.5)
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
    assert not torch.equal(got[key], make_agent()[1].state_dict()[key])


def test_fused_update_reads_loaded_state():
    # A run resumed from a checkpoint loads the loss module's state into a new
    # fused updater: its target copies must see the loaded tensors.
    ref_ac, ref_loss, ref = make_updater("loss_module")
    for step in range(3):
        ref.update(varied_batch(step))
        ref.update_target()
    ac, loss, fused = make_updater("fused")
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
    # ...and the other way round: the loss-module updater keeps its per-tensor loop.
    ref.load_state_dict(copy.deepcopy(fused.state_dict()))
    assert not any(group["fused"] for group in ref.actor_optimizer.param_groups)
    state = ref.critic_optimizer.state_dict()["state"]
    assert int(state[0]["step"]) == 5  # 3 + 2 steps, carried over from the saved state


def test_fused_update_needs_a_her_ddpg_loss():
    ac = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
    plain = DDPGLoss(ac.actor, ac.critic, delay_actor=True)
    kwargs = dict(obs_normalizer=ac.obs_normalizer, goal_normalizer=ac.goal_normalizer)
    with pytest.raises(ValueError, match="implementation='loss_module'"):
        DDPGHERUpdater(plain, implementation="fused", **kwargs)
    updater = DDPGHERUpdater(plain, implementation="loss_module", **kwargs)
    assert updater.implementation is UpdateImplementation.LOSS_MODULE


def test_ddpg_her_learns_point_goal():
    # A light protocol keeps this test short (4 updates per episode, one target
    # update per 10 episodes, where the paper runs 20 and 1); under it the default
    # goal, 10 full-speed steps away, is not reached in this budget, while goals
    # within ~0.6 of the start exercise the whole backbone.
    task = {"goal_center": (-0.2, 0.0), "spread": 0.15}
    torch.manual_seed(0)
    env = make_point_env(num_envs=10, seed=0, **task)
    test_env = make_point_env(num_envs=100, seed=1, **task)
    # 3x64 instead of 3x256 keeps the test fast on one thread.
    ac = make_actor_critic(2, 2, 2, hidden_sizes=(64, 64, 64))
    updater = DDPGHERUpdater(
        HERDDPGLoss(ac.actor, ac.critic),
        obs_normalizer=ac.obs_normalizer,
        goal_normalizer=ac.goal_normalizer,
    )
    sampler = HERSampler(point_reward_fn())
    buffer = TrajectoryReplayBuffer(sampler=sampler, capacity=10_000, batch_size=256)
    buffer.set_rng(torch.Generator().manual_seed(0))
    explore = TensorDictSequential(ac.actor, HERExploration())
    success = []
    for iteration in range(120):
        with torch.no_grad():
            episodes = env.rollout(20, explore, break_when_any_done=False)
        buffer.extend(episodes)
        updater.update_normalizers(sampler.relabel(episodes))
        for _ in range(40):
            updater.update(buffer.sample())
        updater.update_target()
        if iteration % 10 == 9:
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                test = test_env.rollout(20, ac.actor, break_when_any_done=False)
            success.append(float(test["next", "is_success"][:, -1].sum()) / 100)
            if success[-1] >= 0.9:
                break
    assert success[0] < 0.9, success  # it was learnt, not given
    assert success[-1] >= 0.9, success
