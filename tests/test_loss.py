import copy

import pytest
import torch
from ddpg_batches import HIGH, LOW, make_batch, make_loss, varied_batch
from tensordict.nn import TensorDictModule

from torchrl_hgg.loss import HERDDPGLoss
from torchrl_hgg.networks import make_actor_critic


def test_loss_is_ddpg_plus_l2_with_target_actor_and_critic():
    ac, loss = make_loss()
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
    _, loss3 = make_loss(action_l2=3.0)
    _, loss0 = make_loss(action_l2=0.0)
    a3, a0 = loss3(batch.clone())["loss_actor"], loss0(batch.clone())["loss_actor"]
    torch.testing.assert_close(a3 - a0, 3.0 * loss0(batch.clone())["action_penalty"])


@pytest.mark.parametrize("clip_return", [True, False])
def test_target_return_clipping(clip_return):
    ac, loss = make_loss(clip_return=clip_return)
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


def test_loss_takes_the_actors_key_and_bounds():
    ac = make_actor_critic(
        3, 2, 2, action_low=LOW, action_high=HIGH, action_key="u", hidden_sizes=(8,)
    )
    loss = HERDDPGLoss(ac.actor, ac.critic)
    assert loss.action_key == "u"
    assert loss.action_loc is ac.actor.module.action_loc
    assert loss.action_scale is ac.actor.module.action_scale
    # checkpoints of the loss hold its bounds under these keys
    assert {"action_loc", "action_scale"} <= set(loss.state_dict())
    batch = make_batch().rename_key_("action", "u")
    out = loss(batch)
    with torch.no_grad():
        u = ac.actor(batch.clone())["u"]
    expected = ((u - (HIGH + LOW) / 2) / ((HIGH - LOW) / 2)).square().mean()
    torch.testing.assert_close(out["action_penalty"], expected)


def move_away_from_targets(ac, ref_ac):
    """Gives both networks the same parameters, away from their (initial) targets."""
    for net, ref in ((ac.actor, ref_ac.actor), (ac.critic, ref_ac.critic)):
        with torch.no_grad():
            for p, ref_p in zip(net.parameters(), ref.parameters(), strict=True):
                ref_p.add_(0.1 * torch.randn_like(ref_p))
                p.copy_(ref_p)


def assert_same_grads(ac, ref_ac):
    for mine, theirs in zip(
        [*ac.actor.parameters(), *ac.critic.parameters()],
        [*ref_ac.actor.parameters(), *ref_ac.critic.parameters()],
        strict=True,
    ):
        assert torch.equal(mine.grad, theirs.grad)


@pytest.mark.parametrize("clip_return", [True, False])
def test_losses_and_grads_equal_forward_and_backward(clip_return):
    ac, loss = make_loss(action_l2=0.5, clip_return=clip_return)
    ref_ac, ref_loss = make_loss(action_l2=0.5, clip_return=clip_return)
    # Networks away from their targets and normaliser statistics, the same in both.
    move_away_from_targets(ac, ref_ac)
    observations = 2 + torch.randn(50, 3)
    ac.obs_normalizer.update(observations)
    ref_ac.obs_normalizer.update(observations)
    batch = varied_batch(3)
    expected = ref_loss(batch.clone())
    (expected["loss_actor"] + expected["loss_value"]).backward()
    got = loss.losses_and_grads(batch.clone())
    assert set(got.keys()) == set(expected.keys())
    for key in expected.keys():
        assert torch.equal(got[key], expected[key].detach()), key
    assert_same_grads(ac, ref_ac)


def test_direct_networks_hold_the_target_tensors():
    ac, loss = make_loss()
    nets = loss.direct_networks()
    assert nets is loss.direct_networks()  # built once
    assert nets.actor is ac.actor.module and nets.critic is ac.critic.module
    key = ("module", "mlp", "0", "weight")
    assert nets.target_actor.mlp[0].weight is loss.target_actor_network_params.get(key)
    assert nets.target_critic.mlp[0].weight is loss.target_value_network_params.get(key)
    # the live normaliser statistics, not a copy
    mean = nets.target_actor.obs_normalizer.mean
    assert mean.untyped_storage().data_ptr() == ac.obs_normalizer.mean.untyped_storage().data_ptr()
    assert not any(name.startswith("target_actor.") for name in loss.state_dict())


def test_direct_networks_need_a_critic_that_reads_the_action():
    ac = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
    critic = TensorDictModule(
        ac.critic.module,
        in_keys=["observation", "desired_goal", "other_action"],
        out_keys=["state_action_value"],
    )
    loss = HERDDPGLoss(ac.actor, critic)
    with pytest.raises(ValueError, match="reads the actor's 'action'.*'other_action'"):
        loss.direct_networks()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gamma": 1.0}, "gamma"),
        ({"action_l2": -1.0}, "action_l2"),
        ({"loss_function": "huber"}, "'huber'"),
    ],
)
def test_bad_hyperparameters_raise(kwargs, match):
    ac = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match=match):
        HERDDPGLoss(ac.actor, ac.critic, **kwargs)


@pytest.mark.parametrize("path", ["forward", "losses_and_grads"])
def test_targets_are_clipped_to_the_returns_of_a_zero_one_reward(path):
    """A {0, 1} reward (gymnasium-robotics' mazes) has returns in [0, 1 / (1 - gamma)]:
    clipping to the {-1, 0} range [-50, 0] would zero every target (issue #42)."""
    ac, loss = make_loss(reward_range=(0.0, 1.0))
    reward = torch.tensor([[100.0], [-100.0], [1.0], [0.0]])
    batch = make_batch(4, reward=reward)
    target = getattr(loss, path)(batch.clone())["target_value"]
    with torch.no_grad():
        raw = reward + 0.98 * ac.critic(ac.actor(batch["next"].clone()))["state_action_value"]
    assert loss.return_bounds == (0.0, 1 / (1 - 0.98))
    assert target[0] == pytest.approx(50.0) and target[1] == 0.0
    torch.testing.assert_close(target, raw.squeeze(-1).clamp(0.0, 1 / (1 - 0.98)))


def test_return_bounds_follow_the_value_estimators_gamma():
    _, loss = make_loss()
    assert loss.return_bounds == (-1.0 / (1.0 - 0.98), 0.0)  # the constructor's exact gamma
    loss.make_value_estimator(gamma=0.5)
    assert loss.return_bounds == (-2.0, 0.0)
    target = loss(make_batch(4, reward=-torch.ones(4, 1)))["target_value"]
    assert bool(target.ge(-2.0).all())


def test_direct_path_refuses_loss_settings_it_does_not_compute():
    path = "losses_and_grads"
    from torchrl.objectives import ValueEstimators

    _, loss = make_loss()
    loss.make_value_estimator(ValueEstimators.TD1, gamma=0.98)
    with pytest.raises(ValueError, match="TD\\(0\\) targets.*TD1Estimator.*loss_module"):
        getattr(loss, path)(make_batch())
    _, loss = make_loss()
    loss.reduction = "sum"
    with pytest.raises(ValueError, match="reduction is 'sum'"):
        getattr(loss, path)(make_batch())


def test_reward_range_is_validated():
    with pytest.raises(ValueError, match="reward_range must be a RewardRange or a \\(low, high\\)"):
        make_loss(reward_range=3.0)
    with pytest.raises(ValueError, match="low <= high, got low=1.0, high=0.0"):
        make_loss(reward_range=(1.0, 0.0))


@pytest.mark.parametrize("path", ["forward", "losses_and_grads"])
def test_no_bootstrap_past_a_terminal_step(path):
    """An episode that ends early (terminated, e.g. a maze reached with continuing_task=False)
    has no value after its last step: the target is its reward; a truncated end (the
    horizon) still bootstraps."""
    ac, loss = make_loss(reward_range=(0.0, 1.0))
    batch = make_batch(4, reward=torch.tensor([[1.0], [0.0], [1.0], [0.0]]))
    batch["next", "terminated"] = torch.tensor([[True], [True], [False], [False]])
    batch["next", "done"] = torch.tensor([[True], [True], [True], [False]])  # row 2: truncated
    target = getattr(loss, path)(batch.clone())["target_value"]
    with torch.no_grad():
        bootstrap = ac.critic(ac.actor(batch["next"].clone()))["state_action_value"].squeeze(-1)
    expected = batch["next", "reward"].squeeze(-1) + 0.98 * bootstrap * torch.tensor([0, 0, 1, 1])
    torch.testing.assert_close(target, expected.clamp(0.0, 1 / (1 - 0.98)))
    assert target[0] == 1.0 and target[1] == 0.0


def test_state_dict_keys_are_those_of_checkpoints_made_before_the_reward_range():
    """Runs resume from checkpoints written before the bounds followed the estimator: the
    loss's state_dict must hold DDPGLoss's entries and the action bounds, nothing more."""
    from torchrl.objectives import DDPGLoss, ValueEstimators

    ac, loss = make_loss(reward_range=(0.0, 1.0))
    plain = DDPGLoss(ac.actor, ac.critic, delay_actor=True, delay_value=True)
    plain.make_value_estimator(ValueEstimators.TD0, gamma=0.98)
    assert set(loss.state_dict()) == set(plain.state_dict()) | {"action_loc", "action_scale"}
