"""The optimisation step of DDPG + HER: Adam steps of actor and critic, target and normaliser updates.

Hyper-parameters default to the HER baselines values used by HGG (Ren et al.,
NeurIPS 2019, appendix C): Adam 1e-3 for both networks, polyak 0.95 for the
target actor and critic.
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.objectives import DDPGLoss, SoftUpdate

from torchrl_hgg._validation import Choice, check_positive, check_unit
from torchrl_hgg.loss import HERDDPGLoss, trainable_parameters
from torchrl_hgg.normalizer import RunningNormalizer


class UpdateImplementation(Choice):
    """How :class:`DDPGOptimizerStep` computes one update; both give the same update.

    ``"loss_module"``: :meth:`HERDDPGLoss.forward
    <torchrl_hgg.loss.HERDDPGLoss.forward>` (TorchRL's functional parameter
    swaps, tensordict plumbing and TD(0) value estimator), a backward of
    ``loss_actor + loss_value`` and Adam's per-tensor loop.

    ``"fused"``: :meth:`HERDDPGLoss.losses_and_grads
    <torchrl_hgg.loss.HERDDPGLoss.losses_and_grads>` (the same target, losses
    and gradients from direct calls of the networks' ``nn.Module``s on plain
    tensors, one backward per loss restricted to that loss's parameters) and
    Adam's fused kernel. Losses and gradients are bitwise those of
    ``"loss_module"``; the fused Adam kernel rounds differently from the loop,
    a difference of order ``1e-7`` per step, which a long run amplifies as it
    would any rounding change (another thread count or BLAS build).

    ``"manual"``, the recipe's default before issue #42 (a backward written
    out by hand, whose updates were ``"fused"``'s bit for bit and 1.02 times
    faster per cycle), is read as ``"fused"``, so that the configs that name
    it run as before.

    Examples:
        >>> UpdateImplementation("fused")
        <UpdateImplementation.FUSED: 'fused'>
        >>> UpdateImplementation("manual")
        <UpdateImplementation.FUSED: 'fused'>
        >>> UpdateImplementation.parse("compiled", "implementation")
        Traceback (most recent call last):
        ...
        ValueError: Unknown implementation 'compiled'; allowed: 'loss_module', 'fused'.
    """

    LOSS_MODULE = "loss_module"
    FUSED = "fused"

    @classmethod
    def _missing_(cls, value):
        return cls.FUSED if value in RETIRED_UPDATE_IMPLEMENTATIONS else None


# Values that committed configs hold and that now select another member.
RETIRED_UPDATE_IMPLEMENTATIONS = ("manual",)


class DDPGOptimizerStep:
    """The optimisation step of DDPG + HER: minibatch updates, target updates, normalisers.

    Reference: Lillicrap et al., "Continuous control with deep reinforcement
    learning", ICLR 2016, with the HER baselines' schedule (Andrychowicz et al.,
    NeurIPS 2017) as used by Ren et al. (HGG), NeurIPS 2019.

    One :meth:`update` is one Adam step of the critic and one of the actor, from
    a single evaluation of the :class:`~torchrl_hgg.loss.HERDDPGLoss` losses
    (the actor loss uses the critic before its step, as in the HER baselines).
    :meth:`update_target` moves the target actor and critic by polyak
    averaging (TorchRL's :class:`~torchrl.objectives.SoftUpdate`); HGG runs 20
    updates after each episode, then one target update.
    :meth:`update_normalizers` feeds the observation and goal statistics from
    HER-relabelled transitions; the HER baselines do it once per new batch of
    episodes, with :meth:`~torchrl_hgg.replay.HERSampler.relabel` of those
    episodes.

    The ``"fused"`` implementation (see :class:`UpdateImplementation`) calls
    the loss's :meth:`~torchrl_hgg.loss.HERDDPGLoss.direct_networks`, which
    read the loss's parameter and target tensors by reference: move the loss
    to its device before building this step.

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
        >>> from torchrl_hgg import HERDDPGLoss, make_actor_critic
        >>> from torchrl_hgg.replay import HERSampler, TrajectoryReplayBuffer
        >>> from torchrl_hgg.testing import make_point_env, point_reward_fn
        >>> env = make_point_env(num_envs=4, seed=0)
        >>> actor, critic, obs_norm, goal_norm = make_actor_critic(2, 2, 2, hidden_sizes=(32,))
        >>> step = DDPGOptimizerStep(HERDDPGLoss(actor, critic),
        ...                          obs_normalizer=obs_norm, goal_normalizer=goal_norm)
        >>> sampler = HERSampler(point_reward_fn())
        >>> buffer = TrajectoryReplayBuffer(sampler=sampler, capacity=100, batch_size=32)
        >>> episodes = env.rollout(20, actor, break_when_any_done=False)
        >>> _ = buffer.extend(episodes)
        >>> step.update_normalizers(sampler.relabel(episodes))
        >>> for _ in range(2):
        ...     losses = step.update(buffer.sample())
        >>> step.update_target()
        >>> sorted(k for k in losses.keys() if k.startswith("loss"))
        ['loss_actor', 'loss_value']
        >>> step.implementation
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
        fused = self.implementation is not UpdateImplementation.LOSS_MODULE
        actor_params = trainable_parameters(loss_module.actor_network_params)
        critic_params = trainable_parameters(loss_module.value_network_params)
        self.actor_optimizer = torch.optim.Adam(actor_params, lr=actor_lr, fused=fused)
        self.critic_optimizer = torch.optim.Adam(critic_params, lr=critic_lr, fused=fused)
        self.target_updater = SoftUpdate(loss_module, eps=polyak)
        if fused:
            if not isinstance(loss_module, HERDDPGLoss):
                raise ValueError(
                    f"implementation='{self.implementation.value}' computes the HERDDPGLoss "
                    f"losses, got a {type(loss_module)}; use implementation='loss_module'."
                )
            # Built now, so that networks the direct calls cannot serve fail here.
            loss_module.direct_networks()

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
            losses = self.loss_module.losses_and_grads(batch)
        else:
            losses = self.loss_module(batch)
            (losses["loss_actor"] + losses["loss_value"]).backward()
            losses = losses.detach()
        self.critic_optimizer.step()
        self.actor_optimizer.step()
        return losses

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
        stays this step's (``torch.optim.Optimizer.load_state_dict`` alone
        would take the saved one).

        Examples:
            >>> from torchrl_hgg import HERDDPGLoss, make_actor_critic
            >>> actor, critic, obs_norm, goal_norm = make_actor_critic(2, 2, 2, hidden_sizes=(8,))
            >>> saved = DDPGOptimizerStep(HERDDPGLoss(actor, critic), obs_normalizer=obs_norm,
            ...     goal_normalizer=goal_norm, implementation="loss_module").state_dict()
            >>> step = DDPGOptimizerStep(HERDDPGLoss(actor, critic), obs_normalizer=obs_norm,
            ...                          goal_normalizer=goal_norm)
            >>> step.load_state_dict(saved)
            >>> step.actor_optimizer.param_groups[0]["fused"]
            True
        """
        fused = self.implementation is not UpdateImplementation.LOSS_MODULE
        for name in ("actor_optimizer", "critic_optimizer"):
            optimizer = getattr(self, name)
            optimizer.load_state_dict(state_dict[name])
            for group in optimizer.param_groups:
                group["fused"] = fused
