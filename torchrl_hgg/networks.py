"""Goal-conditioned DDPG actor and critic of the HER baselines, and their action bounds.

The networks are those of the HER baselines used by HGG (Ren et al., NeurIPS
2019, appendix C): 3x256 ReLU layers on normalised observation and goal, and a
tanh actor scaled to the action bounds. The actor is the one source of the
action key and bounds: :func:`actor_action` reads them for the loss and the
exploration.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from tensordict import NestedKey
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP

from torchrl_hgg._validation import check_positive_int
from torchrl_hgg.normalizer import RunningNormalizer

Bound = float | Sequence[float] | torch.Tensor


def _bounds(low: Bound, high: Bound, action_dim: int):
    """Action bounds as ``(loc, scale)`` tensors of shape ``[action_dim]``."""
    low = torch.as_tensor(low, dtype=torch.float32)
    high = torch.as_tensor(high, dtype=torch.float32)
    try:
        low, high = low.expand(action_dim).clone(), high.expand(action_dim).clone()
    except RuntimeError:
        raise ValueError(
            f"action bounds of shapes {tuple(low.shape)} and {tuple(high.shape)} do not fit "
            f"action_dim={action_dim}."
        ) from None
    if not bool((high > low).all()):
        raise ValueError(f"action_high must exceed action_low, got low={low} and high={high}.")
    return (high + low) / 2, (high - low) / 2


def _init_like_baselines(mlp: nn.Module) -> nn.Module:
    # The HER baselines build their layers with Xavier-uniform kernels and zero
    # biases; PyTorch's default (Kaiming-uniform) starts from larger outputs.
    for layer in mlp.modules():
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)
    return mlp


def _setup_goal_network(
    net: nn.Module, obs_normalizer, goal_normalizer, action_dim, action_low, action_high
) -> int:
    """The state actor and critic share: the normalisers and the action bounds."""
    action_dim = check_positive_int("action_dim", action_dim)
    net.obs_normalizer = obs_normalizer
    net.goal_normalizer = goal_normalizer
    loc, scale = _bounds(action_low, action_high, action_dim)
    net.register_buffer("action_loc", loc)
    net.register_buffer("action_scale", scale)
    return action_dim


def _baselines_mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int]) -> nn.Module:
    return _init_like_baselines(
        MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=list(hidden_sizes),
            activation_class=nn.ReLU,
        )
    )


class GoalConditionedActor(nn.Module):
    """Deterministic policy ``pi(o, g)``: normalised inputs, an MLP and a scaled tanh.

    Reference: Lillicrap et al. 2016 (DDPG) with the input normalisation of the
    HER baselines (Andrychowicz et al. 2017).

    Args:
        obs_normalizer (RunningNormalizer): normaliser of observations (shared with the critic).
        goal_normalizer (RunningNormalizer): normaliser of goals (shared with the critic).
        action_dim (int): size of the action.

    Keyword Args:
        action_low (float or sequence or Tensor, optional): lower action bound.
            Defaults to ``-1.0``.
        action_high (float or sequence or Tensor, optional): upper action bound.
            Defaults to ``1.0``.
        hidden_sizes (sequence of int, optional): hidden layer widths.
            Defaults to ``(256, 256, 256)``.

    Examples:
        >>> import torch
        >>> actor = GoalConditionedActor(RunningNormalizer(4), RunningNormalizer(2), 3,
        ...                              action_low=0.0, action_high=2.0, hidden_sizes=(8,))
        >>> action = actor(torch.randn(5, 4), torch.randn(5, 2))
        >>> action.shape, bool(((0 <= action) & (action <= 2)).all())
        (torch.Size([5, 3]), True)
    """

    def __init__(
        self,
        obs_normalizer: RunningNormalizer,
        goal_normalizer: RunningNormalizer,
        action_dim: int,
        *,
        action_low: Bound = -1.0,
        action_high: Bound = 1.0,
        hidden_sizes: Sequence[int] = (256, 256, 256),
    ):
        super().__init__()
        action_dim = _setup_goal_network(
            self, obs_normalizer, goal_normalizer, action_dim, action_low, action_high
        )
        self.mlp = _baselines_mlp(
            obs_normalizer.size + goal_normalizer.size, action_dim, hidden_sizes
        )

    def forward(self, observation: torch.Tensor, desired_goal: torch.Tensor) -> torch.Tensor:
        inputs = torch.cat(
            [self.obs_normalizer(observation), self.goal_normalizer(desired_goal)], -1
        )
        return self.action_loc + self.action_scale * torch.tanh(self.mlp(inputs))


class GoalConditionedCritic(nn.Module):
    """Action value ``Q(o, g, a)`` on normalised observation and goal and rescaled action.

    As in the HER baselines, the action enters rescaled to ``[-1, 1]``.

    Args:
        obs_normalizer (RunningNormalizer): normaliser of observations (shared with the actor).
        goal_normalizer (RunningNormalizer): normaliser of goals (shared with the actor).
        action_dim (int): size of the action.

    Keyword Args:
        action_low (float or sequence or Tensor, optional): lower action bound.
            Defaults to ``-1.0``.
        action_high (float or sequence or Tensor, optional): upper action bound.
            Defaults to ``1.0``.
        hidden_sizes (sequence of int, optional): hidden layer widths.
            Defaults to ``(256, 256, 256)``.

    Examples:
        >>> import torch
        >>> critic = GoalConditionedCritic(RunningNormalizer(4), RunningNormalizer(2), 3,
        ...                                hidden_sizes=(8,))
        >>> critic(torch.randn(5, 4), torch.randn(5, 2), torch.zeros(5, 3)).shape
        torch.Size([5, 1])
    """

    def __init__(
        self,
        obs_normalizer: RunningNormalizer,
        goal_normalizer: RunningNormalizer,
        action_dim: int,
        *,
        action_low: Bound = -1.0,
        action_high: Bound = 1.0,
        hidden_sizes: Sequence[int] = (256, 256, 256),
    ):
        super().__init__()
        action_dim = _setup_goal_network(
            self, obs_normalizer, goal_normalizer, action_dim, action_low, action_high
        )
        self.mlp = _baselines_mlp(
            obs_normalizer.size + goal_normalizer.size + action_dim, 1, hidden_sizes
        )

    def forward(
        self, observation: torch.Tensor, desired_goal: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        inputs = torch.cat(
            [
                self.obs_normalizer(observation),
                self.goal_normalizer(desired_goal),
                (action - self.action_loc) / self.action_scale,
            ],
            -1,
        )
        return self.mlp(inputs)


class ActorCritic(NamedTuple):
    """What :func:`make_actor_critic` returns: the two modules and their shared normalisers."""

    actor: TensorDictModule
    critic: TensorDictModule
    obs_normalizer: RunningNormalizer
    goal_normalizer: RunningNormalizer


def make_actor_critic(
    obs_dim: int,
    goal_dim: int,
    action_dim: int,
    *,
    action_low: Bound = -1.0,
    action_high: Bound = 1.0,
    hidden_sizes: Sequence[int] = (256, 256, 256),
    norm_eps: float = 1e-2,
    norm_clip: float = 5.0,
    observation_key: NestedKey = "observation",
    desired_goal_key: NestedKey = "desired_goal",
    action_key: NestedKey = "action",
    state_action_value_key: NestedKey = "state_action_value",
    device: str | torch.device = "cpu",
) -> ActorCritic:
    """Goal-conditioned DDPG actor and critic as ``TensorDictModule``s.

    The actor reads ``[observation_key, desired_goal_key]`` and writes
    ``action_key``; the critic reads ``[observation_key, desired_goal_key,
    action_key]`` and writes ``state_action_value_key``. Both hold the same
    observation and goal :class:`RunningNormalizer`, so raw env tensors can be
    fed to either and a single update of the statistics serves both. The
    action bounds are given here only: the loss and the exploration read them
    (and ``action_key``) from the actor, see :func:`actor_action`.

    Args:
        obs_dim (int): size of the observation.
        goal_dim (int): size of the goal.
        action_dim (int): size of the action.

    Keyword Args:
        action_low (float or sequence or Tensor, optional): lower action bound.
            Defaults to ``-1.0``.
        action_high (float or sequence or Tensor, optional): upper action bound.
            Defaults to ``1.0``.
        hidden_sizes (sequence of int, optional): Defaults to ``(256, 256, 256)``.
        norm_eps (float, optional): std floor of the normalisers. Defaults to ``1e-2``.
        norm_clip (float, optional): clip range of the normalisers. Defaults to ``5.0``.
        observation_key (NestedKey, optional): Defaults to ``"observation"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        action_key (NestedKey, optional): Defaults to ``"action"``.
        state_action_value_key (NestedKey, optional): Defaults to ``"state_action_value"``.
        device (str or torch.device, optional): where the networks and their
            normalisers live; they are initialised on the CPU first, so a seed
            gives the same initial parameters on every device. Defaults to ``"cpu"``.

    Examples:
        >>> from torchrl_hgg.testing import make_point_env
        >>> env = make_point_env(num_envs=2, seed=0)
        >>> actor, critic, obs_norm, goal_norm = make_actor_critic(2, 2, 2)
        >>> td = critic(actor(env.reset()))
        >>> td["action"].shape, td["state_action_value"].shape
        (torch.Size([2, 2]), torch.Size([2, 1]))
        >>> actor.module.obs_normalizer is critic.module.obs_normalizer is obs_norm
        True
    """
    obs_normalizer = RunningNormalizer(
        check_positive_int("obs_dim", obs_dim), eps=norm_eps, clip=norm_clip
    )
    goal_normalizer = RunningNormalizer(
        check_positive_int("goal_dim", goal_dim), eps=norm_eps, clip=norm_clip
    )
    net_kwargs = dict(action_low=action_low, action_high=action_high, hidden_sizes=hidden_sizes)
    actor = TensorDictModule(
        GoalConditionedActor(obs_normalizer, goal_normalizer, action_dim, **net_kwargs),
        in_keys=[observation_key, desired_goal_key],
        out_keys=[action_key],
    )
    critic = TensorDictModule(
        GoalConditionedCritic(obs_normalizer, goal_normalizer, action_dim, **net_kwargs),
        in_keys=[observation_key, desired_goal_key, action_key],
        out_keys=[state_action_value_key],
    )
    actor.to(device)
    critic.to(device)  # the normalisers are shared submodules: they move with both
    return ActorCritic(actor, critic, obs_normalizer, goal_normalizer)


def actor_action(actor: TensorDictModuleBase) -> tuple[NestedKey, torch.Tensor, torch.Tensor]:
    """The key an actor writes its action to, and the action's bounds as ``(loc, scale)``.

    The modules that must agree with the actor (:class:`~torchrl_hgg.loss.HERDDPGLoss`,
    :class:`~torchrl_hgg.exploration.HERExploration`) take the key and bounds
    from here instead of from arguments of their own. The key is the actor's
    single ``out_key``. The bounds ``loc - scale`` to ``loc + scale`` are the
    ``action_loc`` and ``action_scale`` buffers of the actor's module, as
    :class:`GoalConditionedActor` holds them (the tensors themselves, not
    copies); an actor of your own without them gets ``[-1, 1]``, the range of
    a tanh output.

    Args:
        actor (TensorDictModuleBase): the actor, e.g. from :func:`make_actor_critic`.

    Examples:
        >>> actor = make_actor_critic(3, 2, 2, action_low=0.0, action_high=2.0).actor
        >>> key, loc, scale = actor_action(actor)
        >>> key, loc, scale
        ('action', tensor([1., 1.]), tensor([1., 1.]))
        >>> loc is actor.module.action_loc
        True
        >>> from tensordict.nn import TensorDictModule
        >>> actor_action(TensorDictModule(torch.nn.Tanh(), in_keys=["x"], out_keys=["u"]))
        ('u', tensor(0.), tensor(1.))
    """
    out_keys = list(getattr(actor, "out_keys", ()))
    if len(out_keys) != 1:
        raise ValueError(
            f"the actor must write exactly one out_key, its action; got out_keys {out_keys}."
        )
    module = getattr(actor, "module", None)
    loc = getattr(module, "action_loc", None)
    scale = getattr(module, "action_scale", None)
    if loc is None and scale is None:
        return out_keys[0], torch.zeros(()), torch.ones(())
    if not isinstance(loc, torch.Tensor) or not isinstance(scale, torch.Tensor):
        raise ValueError(
            "the actor's module must hold both action_loc and action_scale as tensors, or "
            f"neither (for the bounds [-1, 1]); got action_loc={loc!r}, action_scale={scale!r}."
        )
    return out_keys[0], loc, scale
