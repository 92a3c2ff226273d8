"""Minibatches and a small DDPG + HER loss shared by the loss and optimisation-step tests."""

import torch
from tensordict import TensorDict

from torchrl_hgg.loss import HERDDPGLoss
from torchrl_hgg.networks import make_actor_critic

# Bounds that differ per dimension and are not centred, so a loss or an
# exploration that ignored the actor's bounds would show.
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


def varied_batch(seed):
    # Rewards beyond both return bounds (clipping matters), terminal rows (the
    # bootstrap is masked), and goals tagged by the batch seed.
    gen = torch.Generator().manual_seed(seed)
    batch = make_batch(32, seed=seed, reward=torch.randint(-120, 20, (32, 1), generator=gen) / 2)
    batch["next", "terminated"] = torch.rand(32, 1, generator=gen) < 0.25
    batch["desired_goal"][:, 0] = seed
    batch["next", "desired_goal"][:, 0] = seed
    return batch


def make_loss(**loss_kwargs):
    torch.manual_seed(0)
    ac = make_actor_critic(3, 2, 2, action_low=LOW, action_high=HIGH, hidden_sizes=(32, 32))
    return ac, HERDDPGLoss(ac.actor, ac.critic, **loss_kwargs)
