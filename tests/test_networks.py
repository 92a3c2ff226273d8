import pytest
import torch
from ddpg_batches import HIGH, LOW, make_batch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from torchrl_hgg.networks import actor_action, make_actor_critic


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


def test_actor_action_is_the_actors_key_and_bounds():
    ac = make_actor_critic(3, 2, 2, action_low=LOW, action_high=HIGH, action_key=("agent", "u"))
    key, loc, scale = actor_action(ac.actor)
    assert key == ("agent", "u")
    # the actor's own tensors: whatever reads them cannot disagree with it
    assert loc is ac.actor.module.action_loc and scale is ac.actor.module.action_scale
    torch.testing.assert_close(loc - scale, LOW)
    torch.testing.assert_close(loc + scale, HIGH)


def test_actor_action_of_an_actor_without_bounds():
    actor = TensorDictModule(nn.Linear(3, 2), in_keys=["observation"], out_keys=["action"])
    key, loc, scale = actor_action(actor)
    assert key == "action"
    assert torch.equal(loc, torch.tensor(0.0)) and torch.equal(scale, torch.tensor(1.0))


def test_actor_action_rejects_ambiguous_actors():
    ac = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match=r"one out_key.*'action', 'state_action_value'"):
        actor_action(TensorDictSequential(ac.actor, ac.critic))
    half = nn.Linear(3, 2)
    half.register_buffer("action_loc", torch.zeros(2))
    actor = TensorDictModule(half, in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="action_scale=None"):
        actor_action(actor)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"obs_dim": 0}, "obs_dim"),
        ({"goal_dim": -1}, "goal_dim"),
        ({"action_dim": 0}, "action_dim"),
        ({"action_low": [0, 0, 0]}, "action_dim=2"),
        ({"action_low": 1.0, "action_high": 1.0}, "exceed"),
        ({"norm_eps": 0}, "eps"),
    ],
)
def test_bad_hyperparameters_raise(kwargs, match):
    args = {"obs_dim": 3, "goal_dim": 2, "action_dim": 2, "hidden_sizes": (8,), **kwargs}
    with pytest.raises(ValueError, match=match):
        make_actor_critic(**args)


def test_device_argument_places_networks_and_normalizers():
    # The meta device proves the argument is honoured without needing an accelerator.
    nets = make_actor_critic(3, 2, 2, hidden_sizes=(8,), device="meta")
    tensors = [*nets.actor.parameters(), *nets.critic.parameters(), *nets.actor.buffers()]
    assert tensors and all(t.device.type == "meta" for t in tensors)
    assert nets.obs_normalizer.sum.device.type == "meta"
    cpu = make_actor_critic(3, 2, 2, hidden_sizes=(8,), device="cpu")
    assert all(p.device.type == "cpu" for p in cpu.actor.parameters())
