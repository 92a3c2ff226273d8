"""The DDPG + HER agent: goal-conditioned actor and critic, loss, exploration, updates.

Hyper-parameters default to the HER baselines values used by HGG (Ren et al.,
NeurIPS 2019, appendix C): 3x256 ReLU networks, tanh actor, gamma 0.98, Adam
1e-3, action L2 penalty 1.0, target returns clipped to ``[-1/(1-gamma), 0]``,
polyak 0.95 for the target actor and critic, random actions with probability
0.3 and Gaussian noise 0.2 otherwise.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import NamedTuple

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MLP
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value.functional import td0_return_estimate

from torchrl_hgg._validation import Choice, check_positive, check_positive_int, check_unit
from torchrl_hgg.normalizer import RunningNormalizer

Bound = float | Sequence[float] | torch.Tensor


def _bounds(low: Bound, high: Bound, action_dim: int | None = None):
    """Action bounds as ``(loc, scale)`` tensors of shape ``[action_dim]`` (or broadcastable)."""
    low = torch.as_tensor(low, dtype=torch.float32)
    high = torch.as_tensor(high, dtype=torch.float32)
    if action_dim is not None:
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
) -> ActorCritic:
    """Goal-conditioned DDPG actor and critic as ``TensorDictModule``s.

    The actor reads ``[observation_key, desired_goal_key]`` and writes
    ``action_key``; the critic reads ``[observation_key, desired_goal_key,
    action_key]`` and writes ``state_action_value_key``. Both hold the same
    observation and goal :class:`RunningNormalizer`, so raw env tensors can be
    fed to either and a single update of the statistics serves both.

    Args:
        obs_dim (int): size of the observation.
        goal_dim (int): size of the goal.
        action_dim (int): size of the action.

    Keyword Args:
        action_low (float or sequence or Tensor, optional): Defaults to ``-1.0``.
        action_high (float or sequence or Tensor, optional): Defaults to ``1.0``.
        hidden_sizes (sequence of int, optional): Defaults to ``(256, 256, 256)``.
        norm_eps (float, optional): std floor of the normalisers. Defaults to ``1e-2``.
        norm_clip (float, optional): clip range of the normalisers. Defaults to ``5.0``.
        observation_key (NestedKey, optional): Defaults to ``"observation"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.
        action_key (NestedKey, optional): Defaults to ``"action"``.
        state_action_value_key (NestedKey, optional): Defaults to ``"state_action_value"``.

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
    return ActorCritic(actor, critic, obs_normalizer, goal_normalizer)


class HERDDPGLoss(DDPGLoss):
    """DDPG loss of the HER baselines: target actor and critic, action penalty, clipped returns.

    Reference: Andrychowicz et al., "Hindsight Experience Replay", NeurIPS 2017,
    as used by Ren et al. (HGG), NeurIPS 2019. On top of
    :class:`~torchrl.objectives.DDPGLoss`:

    - the actor loss is ``-mean Q(o, g, pi(o, g)) + action_l2 * mean(u^2)`` where
      ``u = (pi(o, g) - loc) / scale`` is the tanh output before scaling to the
      action bounds;
    - the TD(0) target ``r + gamma * Q'(o', g, pi'(o', g))`` uses a target actor
      *and* a target critic (DDPGLoss keeps only a target critic by default) and
      is clipped to ``[-1/(1-gamma), 0]``, the range of returns of the
      ``{-1, 0}`` reward;
    - the target networks read the *current* normaliser statistics: DDPGLoss
      would clone the normaliser buffers into frozen target copies that
      :class:`~torchrl.objectives.SoftUpdate` never touches (it only averages
      parameters), so the target entries are made to share the live buffers.

    Args:
        actor_network (TensorDictModule): the actor (see :func:`make_actor_critic`).
        value_network (TensorDictModule): the critic.

    Keyword Args:
        gamma (float, optional): discount. Defaults to ``0.98``.
        action_l2 (float, optional): weight of the action penalty. Defaults to ``1.0``.
        clip_return (bool, optional): clip the target to ``[-1/(1-gamma), 0]``.
            Defaults to ``True``.
        action_low (float or sequence or Tensor, optional): lower action bound, to
            recover the pre-scale action. Defaults to ``-1.0``.
        action_high (float or sequence or Tensor, optional): Defaults to ``1.0``.
        action_key (NestedKey, optional): the actor's output. Defaults to ``"action"``.
        loss_function (str, optional): critic regression loss. Defaults to ``"l2"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> actor, critic, *_ = make_actor_critic(3, 2, 2, hidden_sizes=(16,))
        >>> loss = HERDDPGLoss(actor, critic)
        >>> batch = TensorDict({"observation": torch.randn(8, 3), "desired_goal": torch.randn(8, 2),
        ...     "action": torch.rand(8, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(8, 3), "desired_goal": torch.randn(8, 2),
        ...              "reward": -torch.ones(8, 1), "done": torch.zeros(8, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(8, 1, dtype=torch.bool)}}, [8])
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss_actor', 'loss_value']
        >>> bool(out["target_value"].ge(-50).all() and out["target_value"].le(0).all())
        True
    """

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        gamma: float = 0.98,
        action_l2: float = 1.0,
        clip_return: bool = True,
        action_low: Bound = -1.0,
        action_high: Bound = 1.0,
        action_key: NestedKey = "action",
        loss_function: str = "l2",
    ):
        gamma = check_unit("gamma", gamma, closed_right=False)
        if isinstance(action_l2, bool) or not isinstance(action_l2, (int, float)) or action_l2 < 0:
            raise ValueError(f"action_l2 must be a non-negative number, got {action_l2!r}.")
        if loss_function not in ("l1", "l2", "smooth_l1"):
            raise ValueError(
                f"Unknown loss_function {loss_function!r}; allowed: 'l1', 'l2', 'smooth_l1'."
            )
        super().__init__(
            actor_network,
            value_network,
            delay_actor=True,
            delay_value=True,
            loss_function=loss_function,
        )
        self.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        self.gamma = gamma
        self.action_l2 = float(action_l2)
        self.clip_return = bool(clip_return)
        self.return_bounds = (-1.0 / (1.0 - gamma), 0.0)
        self.action_key = action_key
        loc, scale = _bounds(action_low, action_high)
        self.register_buffer("action_loc", loc)
        self.register_buffer("action_scale", scale)
        self._share_target_buffers()

    def _share_target_buffers(self) -> None:
        for name in ("actor_network", "value_network"):
            source = getattr(self, f"{name}_params")
            target = self._modules[f"target_{name}_params"]
            for key, value in source.items(include_nested=True, leaves_only=True):
                if not isinstance(value, nn.Parameter):
                    target.set(key, value)

    def loss_actor(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        weights = self._maybe_get_priority_weight(tensordict)
        td_copy = tensordict.select(
            *self.actor_in_keys, *self.value_exclusive_keys, strict=False
        ).detach()
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td_copy = self.actor_network(td_copy)
        with self._cached_detached_value_params.to_module(
            self.value_network, preserve_module_state=False
        ):
            td_copy = self.value_network(td_copy)
        value = td_copy.get(self.tensor_keys.state_action_value).squeeze(-1)
        loss_actor = self._reduce_loss(-value, tensordict=tensordict, weights=weights)
        pre_scale = (td_copy.get(self.action_key) - self.action_loc) / self.action_scale
        action_penalty = pre_scale.square().mean()
        return loss_actor + self.action_l2 * action_penalty, {
            "action_penalty": action_penalty.detach()
        }

    def loss_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        weights = self._maybe_get_priority_weight(tensordict)
        td_copy = tensordict.select(*self.value_network.in_keys, strict=False).detach()
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(td_copy)
        pred_value = td_copy.get(self.tensor_keys.state_action_value).squeeze(-1)
        with torch.no_grad():
            target_value = self.value_estimator.value_estimate(
                tensordict, target_params=self._cached_target_params
            ).squeeze(-1)
            if self.clip_return:
                target_value = target_value.clamp(*self.return_bounds)
        loss_value = distance_loss(pred_value, target_value, loss_function=self.loss_function)
        loss_value = self._reduce_loss(loss_value, tensordict=tensordict, weights=weights)
        return loss_value, {
            "pred_value": pred_value.detach().mean(),
            "target_value": target_value,
        }


class HERExploration(TensorDictModuleBase):
    """Exploration of the HER baselines, per env: a random action or the noisy policy action.

    Each row of a batch independently takes, with probability ``random_eps``, an
    action drawn uniformly within the bounds, and otherwise the policy action plus
    ``N(0, (noise_std * half-range)^2)`` noise, clipped to the bounds. Acts only
    under ``ExplorationType.RANDOM`` (or when no exploration type is set), like
    TorchRL's exploration modules; put it after the actor in a
    ``TensorDictSequential``.

    Keyword Args:
        action_low (float or sequence or Tensor, optional): Defaults to ``-1.0``.
        action_high (float or sequence or Tensor, optional): Defaults to ``1.0``.
        noise_std (float, optional): Gaussian noise, relative to the half-range of
            the action. Defaults to ``0.2``.
        random_eps (float, optional): probability of a uniformly random action.
            Defaults to ``0.3``.
        action_key (NestedKey, optional): Defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> explore = HERExploration()
        >>> td = TensorDict({"action": torch.zeros(1000, 2)}, [1000])
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     bool(explore(td.clone())["action"].eq(0).all())
        True
        >>> _ = torch.manual_seed(0)
        >>> action = explore(td.clone())["action"]  # std: sqrt(0.7 * 0.2**2 + 0.3 / 3) = 0.36
        >>> bool(action.abs().le(1).all()), bool(0.33 < action.std() < 0.39)
        (True, True)
    """

    def __init__(
        self,
        *,
        action_low: Bound = -1.0,
        action_high: Bound = 1.0,
        noise_std: float = 0.2,
        random_eps: float = 0.3,
        action_key: NestedKey = "action",
    ):
        super().__init__()
        self.in_keys = [action_key]
        self.out_keys = [action_key]
        self.action_key = action_key
        if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)) or noise_std < 0:
            raise ValueError(f"noise_std must be a non-negative number, got {noise_std!r}.")
        self.noise_std = float(noise_std)
        self.random_eps = check_unit("random_eps", random_eps)
        loc, scale = _bounds(action_low, action_high)
        self.register_buffer("action_loc", loc)
        self.register_buffer("action_scale", scale)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key)
        low, high = self.action_loc - self.action_scale, self.action_loc + self.action_scale
        noisy = action + self.noise_std * self.action_scale * torch.randn_like(action)
        noisy = torch.clamp(noisy, low, high)
        uniform = low + 2 * self.action_scale * torch.rand_like(action)
        take_random = torch.rand(action.shape[:-1], device=action.device) < self.random_eps
        tensordict.set(self.action_key, torch.where(take_random.unsqueeze(-1), uniform, noisy))
        return tensordict


class UpdateImplementation(Choice):
    """How :class:`DDPGHERUpdater` computes one update; both give the same update.

    ``"loss_module"``: a forward of :class:`HERDDPGLoss` (TorchRL's functional
    parameter swaps, tensordict plumbing and TD(0) value estimator), a backward
    of ``loss_actor + loss_value`` and Adam's per-tensor loop.

    ``"fused"``: the same target, losses and gradients from direct calls of the
    networks' ``nn.Module``s on plain tensors (the target networks are copies
    of the modules that hold the loss module's target tensors themselves), one
    backward per loss restricted to that loss's parameters, and Adam's fused
    kernel. Losses and gradients are bitwise those of ``"loss_module"``; the
    fused Adam kernel rounds differently from the loop, a difference of order
    ``1e-7`` per step, which a long run amplifies as it would any rounding
    change (another thread count or BLAS build).

    Examples:
        >>> UpdateImplementation("fused")
        <UpdateImplementation.FUSED: 'fused'>
        >>> UpdateImplementation.parse("compiled", "implementation")
        Traceback (most recent call last):
        ...
        ValueError: Unknown implementation 'compiled'; allowed: 'loss_module', 'fused'.
    """

    LOSS_MODULE = "loss_module"
    FUSED = "fused"


class DDPGHERUpdater:
    """The optimisation steps of DDPG + HER: minibatch updates, target updates, normalisers.

    One :meth:`update` is one Adam step of the critic and one of the actor, from
    a single evaluation of the :class:`HERDDPGLoss` losses (the actor loss uses
    the critic before its step, as in the HER baselines). :meth:`update_target`
    moves the target actor and critic by polyak averaging; HGG runs 20 updates
    after each episode, then one target update. :meth:`update_normalizers` feeds
    the observation and goal statistics from HER-relabelled transitions; the HER
    baselines do it once per new batch of episodes, with
    :meth:`~torchrl_hgg.replay.HERSampler.relabel` of those episodes.

    The ``"fused"`` implementation (see :class:`UpdateImplementation`) reads the
    loss module's parameter and target tensors by reference: they are updated
    in place by the optimisers, by :meth:`update_target` and by
    ``loss_module.load_state_dict``, but a loss module moved to another device
    after the updater is built would leave it with the old tensors.

    Args:
        loss_module (HERDDPGLoss): the loss, whose networks are updated. The
            ``"loss_module"`` implementation accepts any
            :class:`~torchrl.objectives.DDPGLoss`.

    Keyword Args:
        obs_normalizer (RunningNormalizer): the observation normaliser of the networks.
        goal_normalizer (RunningNormalizer): the goal normaliser of the networks.
        actor_lr (float, optional): Defaults to ``1e-3``.
        critic_lr (float, optional): Defaults to ``1e-3``.
        polyak (float, optional): weight of the old target parameters in
            ``SoftUpdate(eps=polyak)``. Defaults to ``0.95``.
        implementation (UpdateImplementation or str, optional): ``"fused"`` or
            ``"loss_module"``. Defaults to ``"fused"``: for Fetch-sized 3x256
            networks and minibatches of 256, 1.25 to 1.3 times faster on one
            CPU thread (``benchmarks/ddpg_update.py``, ``benchmarks/cycle.py``).
        observation_key (NestedKey, optional): Defaults to ``"observation"``.
        desired_goal_key (NestedKey, optional): Defaults to ``"desired_goal"``.

    Examples:
        >>> import torch
        >>> from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> env = make_point_env(num_envs=4, seed=0)
        >>> actor, critic, obs_norm, goal_norm = make_actor_critic(2, 2, 2, hidden_sizes=(32,))
        >>> updater = DDPGHERUpdater(HERDDPGLoss(actor, critic),
        ...                          obs_normalizer=obs_norm, goal_normalizer=goal_norm)
        >>> sampler = HERSampler(point_reward_fn())
        >>> buffer = TrajectoryReplayBuffer(sampler=sampler, capacity=100, batch_size=32)
        >>> episodes = env.rollout(20, actor, break_when_any_done=False)
        >>> _ = buffer.extend(episodes)
        >>> updater.update_normalizers(sampler.relabel(episodes))
        >>> for _ in range(2):
        ...     losses = updater.update(buffer.sample())
        >>> updater.update_target()
        >>> sorted(k for k in losses.keys() if k.startswith("loss"))
        ['loss_actor', 'loss_value']
        >>> updater.implementation
        <UpdateImplementation.FUSED: 'fused'>
    """

    def __init__(
        self,
        loss_module: HERDDPGLoss,
        *,
        obs_normalizer: RunningNormalizer,
        goal_normalizer: RunningNormalizer,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        polyak: float = 0.95,
        implementation: UpdateImplementation | str = UpdateImplementation.FUSED,
        observation_key: NestedKey = "observation",
        desired_goal_key: NestedKey = "desired_goal",
    ):
        if not isinstance(loss_module, DDPGLoss):
            raise ValueError(f"loss_module must be a DDPGLoss, got {type(loss_module)}.")
        self.implementation = UpdateImplementation.parse(implementation, "implementation")
        self.loss_module = loss_module
        self.obs_normalizer = obs_normalizer
        self.goal_normalizer = goal_normalizer
        self.observation_key = observation_key
        self.desired_goal_key = desired_goal_key
        polyak = check_unit("polyak", polyak, closed_right=False)
        actor_lr = check_positive("actor_lr", actor_lr)
        critic_lr = check_positive("critic_lr", critic_lr)
        fused = self.implementation is UpdateImplementation.FUSED
        self._actor_params = _trainable(loss_module.actor_network_params)
        self._critic_params = _trainable(loss_module.value_network_params)
        self.actor_optimizer = torch.optim.Adam(self._actor_params, lr=actor_lr, fused=fused)
        self.critic_optimizer = torch.optim.Adam(self._critic_params, lr=critic_lr, fused=fused)
        self.target_updater = SoftUpdate(loss_module, eps=polyak)
        if fused:
            self._prepare_fused(loss_module)

    def _prepare_fused(self, loss: DDPGLoss) -> None:
        if not isinstance(loss, HERDDPGLoss):
            raise ValueError(
                f"implementation='fused' computes the HERDDPGLoss losses, got a {type(loss)}; "
                "use implementation='loss_module'."
            )
        actor, critic = loss.actor_network, loss.value_network
        for name, net in (("actor", actor), ("critic", critic)):
            if not isinstance(net, TensorDictModule) or len(net.out_keys) != 1:
                raise ValueError(
                    f"implementation='fused' needs a TensorDictModule {name} with one out_key, "
                    f"got {net!r}; use implementation='loss_module'."
                )
        action_key = unravel_key(actor.out_keys[0])
        critic_keys = [unravel_key(key) for key in critic.in_keys]
        if action_key not in critic_keys:
            raise ValueError(
                f"implementation='fused' needs a critic that reads the actor's {action_key!r}, "
                f"got in_keys {critic.in_keys}; use implementation='loss_module'."
            )
        self._actor = actor.module
        self._critic = critic.module
        # Module copies that hold the target tensors themselves (not clones), so
        # that they follow SoftUpdate, load_state_dict and the shared normalisers.
        self._target_actor = copy.deepcopy(actor)
        loss.target_actor_network_params.to_module(self._target_actor, preserve_module_state=False)
        self._target_actor = self._target_actor.module
        self._target_critic = copy.deepcopy(critic)
        loss.target_value_network_params.to_module(self._target_critic, preserve_module_state=False)
        self._target_critic = self._target_critic.module
        self._actor_keys = [unravel_key(key) for key in actor.in_keys]
        self._critic_keys = critic_keys
        self._action_index = critic_keys.index(action_key)
        self._next_actor_keys = [unravel_key(("next", key)) for key in actor.in_keys]
        self._next_critic_keys = [unravel_key(("next", key)) for key in critic.in_keys]
        keys = loss.tensor_keys
        self._reward_key = unravel_key(("next", keys.reward))
        self._done_key = unravel_key(("next", keys.done))
        self._terminated_key = unravel_key(("next", keys.terminated))

    def update_normalizers(self, transitions: TensorDictBase) -> None:
        """Adds the observations and (relabelled) goals of ``transitions`` to the statistics."""
        self.obs_normalizer.update(transitions.get(self.observation_key))
        self.goal_normalizer.update(transitions.get(self.desired_goal_key))

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One critic and one actor step on a (relabelled) minibatch; returns the detached losses.

        The returned tensordict holds ``loss_actor``, ``loss_value``,
        ``pred_value`` (mean prediction), ``target_value`` (per transition) and
        ``action_penalty``, whichever the implementation.
        """
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.critic_optimizer.zero_grad(set_to_none=True)
        if self.implementation is UpdateImplementation.FUSED:
            losses = self._fused_losses_and_grads(batch)
        else:
            losses = self.loss_module(batch)
            (losses["loss_actor"] + losses["loss_value"]).backward()
            losses = losses.detach()
        self.critic_optimizer.step()
        self.actor_optimizer.step()
        return losses

    def _critic_inputs(self, batch: TensorDictBase, keys: list, action: torch.Tensor) -> list:
        inputs = [batch.get(key) for key in keys[: self._action_index]]
        return [*inputs, action, *(batch.get(key) for key in keys[self._action_index + 1 :])]

    def _fused_losses_and_grads(self, batch: TensorDictBase) -> TensorDictBase:
        loss = self.loss_module
        with torch.no_grad():
            next_action = self._target_actor(*(batch.get(key) for key in self._next_actor_keys))
            next_value = self._target_critic(
                *self._critic_inputs(batch, self._next_critic_keys, next_action)
            )
            done = batch.get(self._done_key)
            target_value = td0_return_estimate(
                gamma=loss.value_estimator.gamma,
                next_state_value=next_value,
                reward=batch.get(self._reward_key),
                terminated=batch.get(self._terminated_key, done),
            ).squeeze(-1)
            if loss.clip_return:
                target_value = target_value.clamp(*loss.return_bounds)
        action = batch.get(self._critic_keys[self._action_index])
        pred_value = self._critic(*self._critic_inputs(batch, self._critic_keys, action))
        pred_value = pred_value.squeeze(-1)
        loss_value = distance_loss(
            pred_value, target_value, loss_function=loss.loss_function
        ).mean()
        policy_action = self._actor(*(batch.get(key) for key in self._actor_keys))
        policy_value = self._critic(*self._critic_inputs(batch, self._critic_keys, policy_action))
        pre_scale = (policy_action - loss.action_loc) / loss.action_scale
        action_penalty = pre_scale.square().mean()
        loss_actor = (-policy_value.squeeze(-1)).mean() + loss.action_l2 * action_penalty
        # The actor loss reaches the critic only as a function of the action: a
        # backward restricted to the actor's parameters leaves the critic's
        # gradient to the value loss alone, as the loss module's detached copy does.
        torch.autograd.backward(loss_value, inputs=self._critic_params)
        torch.autograd.backward(loss_actor, inputs=self._actor_params)
        return TensorDict(
            {
                "loss_actor": loss_actor.detach(),
                "loss_value": loss_value.detach(),
                "pred_value": pred_value.detach().mean(),
                "target_value": target_value,
                "action_penalty": action_penalty.detach(),
            },
            batch_size=[],
        )

    def update_target(self) -> None:
        """Polyak update of the target actor and critic."""
        self.target_updater.step()

    def state_dict(self) -> dict:
        """The two optimisers' states, as ``"actor_optimizer"`` and ``"critic_optimizer"``.

        The networks and their targets are in ``loss_module.state_dict()``.
        """
        return {
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }

    def load_state_dict(self, state_dict: dict) -> None:
        """Loads the ``"actor_optimizer"`` and ``"critic_optimizer"`` entries of ``state_dict``.

        States saved by either implementation load into either; the Adam kernel
        stays this updater's (``torch.optim.Optimizer.load_state_dict`` alone
        would take the saved one).

        Examples:
            >>> actor, critic, obs_norm, goal_norm = make_actor_critic(2, 2, 2, hidden_sizes=(8,))
            >>> saved = DDPGHERUpdater(HERDDPGLoss(actor, critic), obs_normalizer=obs_norm,
            ...     goal_normalizer=goal_norm, implementation="loss_module").state_dict()
            >>> updater = DDPGHERUpdater(HERDDPGLoss(actor, critic), obs_normalizer=obs_norm,
            ...                          goal_normalizer=goal_norm)
            >>> updater.load_state_dict(saved)
            >>> updater.actor_optimizer.param_groups[0]["fused"]
            True
        """
        fused = self.implementation is UpdateImplementation.FUSED
        for name in ("actor_optimizer", "critic_optimizer"):
            optimizer = getattr(self, name)
            optimizer.load_state_dict(state_dict[name])
            for group in optimizer.param_groups:
                group["fused"] = fused


def _trainable(params: TensorDictBase) -> list[nn.Parameter]:
    return [p for p in params.values(include_nested=True, leaves_only=True) if p.requires_grad]
