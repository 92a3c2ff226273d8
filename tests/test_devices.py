"""Library pieces on a device other than the CPU (issue #42: the recipe's update path of the
time built a CPU tensor inside the update and crashed on its first update with device=cuda).

PyTorch's ``meta`` device has shapes and dtypes but no data: any CPU tensor mixed into
a computation on it raises, as it would on a GPU, so these tests find device mix-ups on
a machine without one. What must read data cannot run there and is left out: the
matching (networkx), TorchRL's target updater (no meta kernel for ``is_set_to``) and the
replay sampler (its episode checks branch on stored flags).
"""

import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_hgg import HERDDPGLoss, make_actor_critic

META = torch.device("meta")


def transitions(batch_size=8):
    return TensorDict(
        {
            "observation": torch.randn(batch_size, 3),
            "desired_goal": torch.randn(batch_size, 2),
            "action": torch.rand(batch_size, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(batch_size, 3),
                "desired_goal": torch.randn(batch_size, 2),
                "reward": -torch.ones(batch_size, 1),
                "done": torch.zeros(batch_size, 1, dtype=torch.bool),
                "terminated": torch.zeros(batch_size, 1, dtype=torch.bool),
            },
        },
        [batch_size],
    )


@pytest.mark.parametrize("path", ["forward", "losses_and_grads"])
@pytest.mark.parametrize("reward_range", [(-1.0, 0.0), (0.0, 1.0)])
def test_every_loss_path_stays_on_the_networks_device(path, reward_range):
    nets = make_actor_critic(3, 2, 2, hidden_sizes=(8,), device=META)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchRL: no target updater attached (none is needed)
        loss = HERDDPGLoss(nets.actor, nets.critic, reward_range=reward_range)
        out = getattr(loss, path)(transitions().to(META))
    assert out["loss_value"].device == META and out["loss_actor"].device == META
    assert all(p.grad is None or p.grad.device == META for p in loss.parameters())


def test_stacked_agents_stay_on_their_device():
    """Stacked seeds (issue #43): the policy forward, the critic, the target update and the
    normaliser statistics compute on the networks' device, with no CPU tensor mixed in."""
    from torchrl_hgg.stacking import StackedDDPG, StackedHERExploration

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        losses = [
            HERDDPGLoss(*make_actor_critic(3, 2, 2, hidden_sizes=(8,), device=META)[:2])
            for _ in range(2)
        ]
        stack = StackedDDPG(losses)
    observation, goal = torch.randn(2, 4, 3).to(META), torch.randn(2, 4, 2).to(META)
    action = stack.act(observation, goal)
    assert action.device == META and stack.value(observation, goal, action).device == META
    stack.update_target()
    stack.update_normalizers(
        TensorDict(observation=observation, desired_goal=goal, batch_size=[2, 4])
    )
    assert stack.obs_normalizer.mean.device == META
    explore = StackedHERExploration(stack, [torch.Generator(), torch.Generator()])
    td = explore(TensorDict(action=action.reshape(8, 2), batch_size=[8]))
    assert td["action"].device == META
