"""The DDPG loss of the HER baselines: target actor and critic, action penalty, clipped returns.

Hyper-parameters default to the HER baselines values used by HGG (Ren et al.,
NeurIPS 2019, appendix C): gamma 0.98, action L2 penalty 1.0, target returns
clipped to ``[-1/(1-gamma), 0]``. The loss is computed one of two ways, with
the same results: :meth:`HERDDPGLoss.forward` (TorchRL's loss-module path) and
:meth:`HERDDPGLoss.losses_and_grads` (direct calls of the networks' modules).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import DDPGLoss, ValueEstimators
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator
from torchrl.objectives.value.functional import td0_return_estimate

from torchrl_hgg._validation import check_unit
from torchrl_hgg.networks import actor_action
from torchrl_hgg.rewards import RewardRange


def trainable_parameters(params: TensorDictBase) -> list[nn.Parameter]:
    """The parameters of a loss's network parameters that require a gradient.

    Examples:
        >>> from torchrl_hgg import make_actor_critic
        >>> actor, critic, *_ = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
        >>> [p.shape for p in trainable_parameters(HERDDPGLoss(actor, critic).actor_network_params)]
        [torch.Size([8, 5]), torch.Size([8]), torch.Size([2, 8]), torch.Size([2])]
    """
    return [p for p in params.values(include_nested=True, leaves_only=True) if p.requires_grad]


class DirectNetworks(NamedTuple):
    """The networks of a :class:`HERDDPGLoss` as ``nn.Module``s called on plain tensors.

    What :meth:`HERDDPGLoss.losses_and_grads` calls: ``actor`` and ``critic``
    are the networks' own modules (``TensorDictModule.module``); ``target_actor``
    and ``target_critic`` are copies of them that hold the loss's target
    tensors themselves, not clones, so that they follow
    :class:`~torchrl.objectives.SoftUpdate`, ``load_state_dict`` and the shared
    normaliser statistics.

    Examples:
        >>> import torch
        >>> from torchrl_hgg import make_actor_critic
        >>> actor, critic, *_ = make_actor_critic(3, 2, 2, hidden_sizes=(8,))
        >>> nets = HERDDPGLoss(actor, critic).direct_networks()
        >>> nets.actor is actor.module
        True
        >>> nets.target_critic(torch.zeros(1, 3), torch.zeros(1, 2), nets.actor(torch.zeros(1, 3),
        ...     torch.zeros(1, 2))).shape
        torch.Size([1, 1])
    """

    actor: nn.Module
    critic: nn.Module
    target_actor: nn.Module
    target_critic: nn.Module


@dataclass(frozen=True)
class _DirectCalls:
    """What :meth:`HERDDPGLoss.losses_and_grads` reads: networks, batch keys and parameters."""

    networks: DirectNetworks
    actor_keys: list
    next_actor_keys: list
    critic_keys: list
    next_critic_keys: list
    action_index: int
    reward_key: NestedKey
    done_key: NestedKey
    terminated_key: NestedKey
    actor_params: list
    critic_params: list

    def critic_inputs(self, batch: TensorDictBase, keys: list, action: torch.Tensor) -> list:
        inputs = [batch.get(key) for key in keys[: self.action_index]]
        return [*inputs, action, *(batch.get(key) for key in keys[self.action_index + 1 :])]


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
      is clipped to the range of discounted returns of the env's reward,
      ``[-1/(1-gamma), 0]`` for the paper's ``{-1, 0}`` reward and
      ``[0, 1/(1-gamma)]`` for a ``{0, 1}`` one (see
      :class:`~torchrl_hgg.rewards.RewardRange`), with the gamma of the value
      estimator at the time of the call;
    - the target networks read the *current* normaliser statistics: DDPGLoss
      would clone the normaliser buffers into frozen target copies that
      :class:`~torchrl.objectives.SoftUpdate` never touches (it only averages
      parameters), so the target entries are made to share the live buffers.

    The action key and the bounds ``loc +- scale`` are the actor's (see
    :func:`~torchrl_hgg.networks.actor_action`). :meth:`forward` computes the
    losses through TorchRL's functional parameter swaps and value estimator;
    :meth:`losses_and_grads` computes the same losses, and their gradients, from
    direct calls of the networks' modules.

    Args:
        actor_network (TensorDictModule): the actor (see
            :func:`~torchrl_hgg.networks.make_actor_critic`); it writes one
            ``out_key``, the action.
        value_network (TensorDictModule): the critic.

    Keyword Args:
        gamma (float, optional): discount. Defaults to ``0.98``.
        action_l2 (float, optional): weight of the action penalty. Defaults to ``1.0``.
        clip_return (bool, optional): clip the target to the return bounds of
            ``reward_range``. Defaults to ``True``.
        reward_range (RewardRange or (low, high), optional): the lowest and
            highest reward of a step. Defaults to ``(-1.0, 0.0)``, the paper's
            sparse reward; ``(0.0, 1.0)`` for gymnasium-robotics' mazes (see
            :func:`~torchrl_hgg.rewards.reward_range_of`).
        loss_function (str, optional): critic regression loss. Defaults to ``"l2"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_hgg import make_actor_critic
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
        >>> direct = loss.losses_and_grads(batch)
        >>> bool(direct["loss_value"] == out["loss_value"].detach())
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
        reward_range: RewardRange | tuple[float, float] = (-1.0, 0.0),
        loss_function: str = "l2",
    ):
        gamma = check_unit("gamma", gamma, closed_right=False)
        if isinstance(action_l2, bool) or not isinstance(action_l2, (int, float)) or action_l2 < 0:
            raise ValueError(f"action_l2 must be a non-negative number, got {action_l2!r}.")
        if loss_function not in ("l1", "l2", "smooth_l1"):
            raise ValueError(
                f"Unknown loss_function {loss_function!r}; allowed: 'l1', 'l2', 'smooth_l1'."
            )
        action_key, loc, scale = actor_action(actor_network)
        super().__init__(
            actor_network,
            value_network,
            delay_actor=True,
            delay_value=True,
            loss_function=loss_function,
        )
        self.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        # A plain reference, not a registered submodule: the loss's state_dict (and so
        # every checkpoint) keeps the keys it had.
        object.__setattr__(self, "_constructed_estimator", self.value_estimator)
        self.gamma = gamma
        self.action_l2 = float(action_l2)
        self.clip_return = bool(clip_return)
        self.reward_range = RewardRange.parse(reward_range)
        self.action_key = action_key
        # The actor's own tensors, registered here too so that the loss's
        # state_dict keeps the "action_loc" and "action_scale" entries that
        # saved checkpoints hold.
        self.register_buffer("action_loc", loc)
        self.register_buffer("action_scale", scale)
        self._share_target_buffers()
        self._direct = None

    def _share_target_buffers(self) -> None:
        for name in ("actor_network", "value_network"):
            source = getattr(self, f"{name}_params")
            target = self._modules[f"target_{name}_params"]
            for key, value in source.items(include_nested=True, leaves_only=True):
                if not isinstance(value, nn.Parameter):
                    target.set(key, value)

    def _action_penalty(self, action: torch.Tensor) -> torch.Tensor:
        pre_scale = (action - self.action_loc) / self.action_scale
        return pre_scale.square().mean()

    @property
    def return_bounds(self) -> tuple[float, float]:
        """The clip of the TD target: ``reward_range``'s returns under the value estimator's gamma."""
        # While the constructor's estimator is in use its gamma is the constructor's,
        # whose exact float gives the bounds bit for bit as before they followed the
        # estimator; one made since (make_value_estimator(gamma=...)) holds its gamma
        # as a tensor on the loss's device, read here.
        if self.value_estimator is self._constructed_estimator:
            return self.reward_range.return_bounds(self.gamma)
        return self.reward_range.return_bounds(float(self.value_estimator.gamma))

    def _check_direct_settings(self, method: str) -> None:
        """The direct paths compute TD(0) targets and mean losses: refuse other loss settings."""
        if not isinstance(self.value_estimator, TD0Estimator):
            raise ValueError(
                f"{method} computes TD(0) targets, but this loss's value estimator is "
                f"{type(self.value_estimator).__name__}: use forward() "
                "(implementation='loss_module'), which honours it."
            )
        if self.reduction != "mean":
            raise ValueError(
                f"{method} averages the losses over the batch, but this loss's reduction is "
                f"{self.reduction!r}: use forward() (implementation='loss_module')."
            )

    def _clip_target(self, target_value: torch.Tensor) -> torch.Tensor:
        return target_value.clamp(*self.return_bounds) if self.clip_return else target_value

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
        action_penalty = self._action_penalty(td_copy.get(self.action_key))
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
            target_value = self._clip_target(target_value)
        loss_value = distance_loss(pred_value, target_value, loss_function=self.loss_function)
        loss_value = self._reduce_loss(loss_value, tensordict=tensordict, weights=weights)
        return loss_value, {
            "pred_value": pred_value.detach().mean(),
            "target_value": target_value,
        }

    def direct_networks(self) -> DirectNetworks:
        """The networks that :meth:`losses_and_grads` calls, built on the first call.

        They read the loss's parameter and target tensors by reference: those
        are updated in place by optimisers, by
        :class:`~torchrl.objectives.SoftUpdate` and by ``load_state_dict``, but
        a loss moved to another device after this first call would leave the
        direct networks with the old tensors.

        Raises:
            ValueError: if the actor or critic is not a ``TensorDictModule``
                with one ``out_key``, or the critic does not read the actor's
                action; :meth:`forward` still computes the losses.
        """
        return self._direct_calls().networks

    def _direct_calls(self) -> _DirectCalls:
        if self._direct is None:
            self._direct = self._build_direct_calls()
        return self._direct

    def _build_direct_calls(self) -> _DirectCalls:
        actor, critic = self.actor_network, self.value_network
        for name, net in (("actor", actor), ("critic", critic)):
            if not isinstance(net, TensorDictModule) or len(net.out_keys) != 1:
                raise ValueError(
                    f"losses_and_grads needs a TensorDictModule {name} with one out_key, got "
                    f"{net!r}; use forward() (implementation='loss_module')."
                )
        action_key = unravel_key(self.action_key)
        critic_keys = [unravel_key(key) for key in critic.in_keys]
        if action_key not in critic_keys:
            raise ValueError(
                f"losses_and_grads needs a critic that reads the actor's {action_key!r}, got "
                f"in_keys {critic.in_keys}; use forward() (implementation='loss_module')."
            )
        target_actor = copy.deepcopy(actor)
        self.target_actor_network_params.to_module(target_actor, preserve_module_state=False)
        target_critic = copy.deepcopy(critic)
        self.target_value_network_params.to_module(target_critic, preserve_module_state=False)
        keys = self.tensor_keys
        return _DirectCalls(
            networks=DirectNetworks(
                actor.module, critic.module, target_actor.module, target_critic.module
            ),
            actor_keys=[unravel_key(key) for key in actor.in_keys],
            next_actor_keys=[unravel_key(("next", key)) for key in actor.in_keys],
            critic_keys=critic_keys,
            next_critic_keys=[unravel_key(("next", key)) for key in critic.in_keys],
            action_index=critic_keys.index(action_key),
            reward_key=unravel_key(("next", keys.reward)),
            done_key=unravel_key(("next", keys.done)),
            terminated_key=unravel_key(("next", keys.terminated)),
            actor_params=trainable_parameters(self.actor_network_params),
            critic_params=trainable_parameters(self.value_network_params),
        )

    def losses_and_grads(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The losses of :meth:`forward`, back-propagated, from direct calls of the networks.

        Calls the :meth:`direct_networks` on plain tensors, with one backward
        per loss restricted to that loss's network: the critic's gradient comes
        from the value loss alone and the actor's from the actor loss, as a
        backward of ``loss_actor + loss_value`` from :meth:`forward` gives them.
        Losses and gradients are bitwise those of that path. Gradients
        accumulate into the parameters' ``grad``.

        Args:
            tensordict (TensorDictBase): a minibatch of transitions, as for :meth:`forward`.

        Returns:
            the detached ``loss_actor``, ``loss_value``, ``pred_value`` (mean
            prediction), ``target_value`` (per transition) and ``action_penalty``.
        """
        self._check_direct_settings("losses_and_grads")
        calls = self._direct_calls()
        nets = calls.networks
        with torch.no_grad():
            next_action = nets.target_actor(*(tensordict.get(key) for key in calls.next_actor_keys))
            next_value = nets.target_critic(
                *calls.critic_inputs(tensordict, calls.next_critic_keys, next_action)
            )
            done = tensordict.get(calls.done_key)
            target_value = td0_return_estimate(
                gamma=self.value_estimator.gamma,
                next_state_value=next_value,
                reward=tensordict.get(calls.reward_key),
                terminated=tensordict.get(calls.terminated_key, done),
            ).squeeze(-1)
            target_value = self._clip_target(target_value)
        action = tensordict.get(calls.critic_keys[calls.action_index])
        pred_value = nets.critic(*calls.critic_inputs(tensordict, calls.critic_keys, action))
        pred_value = pred_value.squeeze(-1)
        loss_value = distance_loss(
            pred_value, target_value, loss_function=self.loss_function
        ).mean()
        policy_action = nets.actor(*(tensordict.get(key) for key in calls.actor_keys))
        policy_value = nets.critic(
            *calls.critic_inputs(tensordict, calls.critic_keys, policy_action)
        )
        action_penalty = self._action_penalty(policy_action)
        loss_actor = (-policy_value.squeeze(-1)).mean() + self.action_l2 * action_penalty
        # The actor loss reaches the critic only as a function of the action: a
        # backward restricted to the actor's parameters leaves the critic's
        # gradient to the value loss alone, as forward()'s detached copy does.
        torch.autograd.backward(loss_value, inputs=calls.critic_params)
        torch.autograd.backward(loss_actor, inputs=calls.actor_params)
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
