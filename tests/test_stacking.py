"""Stacked seeds (issue #43): S agents in [S, ...] tensors train as S single agents would."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_hgg import DDPGOptimizerStep, HERDDPGLoss, make_actor_critic
from torchrl_hgg.normalizer import RunningNormalizer
from torchrl_hgg.stacking import StackedDDPG, StackedNormalizer

OBS, GOAL, ACTION, HIDDEN = 5, 3, 2, (32, 32)


def seed_loss(seed, **loss_kwargs):
    torch.manual_seed(seed)
    nets = make_actor_critic(OBS, GOAL, ACTION, hidden_sizes=HIDDEN, action_low=-2.0)
    return nets, HERDDPGLoss(nets.actor, nets.critic, **loss_kwargs)


def transitions(seeds, batch, generator):
    def draw(*shape):
        return torch.randn(seeds, batch, *shape, generator=generator)

    terminated = torch.rand(seeds, batch, 1, generator=generator) < 0.1
    return TensorDict(
        {
            "observation": 1 + 2 * draw(OBS),
            "desired_goal": draw(GOAL),
            "action": torch.rand(seeds, batch, ACTION, generator=generator) * 4 - 2,
            "next": {
                "observation": 1 + 2 * draw(OBS),
                "desired_goal": draw(GOAL),
                # Rewards past both return bounds: the clip is exercised.
                "reward": -torch.randint(0, 3, (seeds, batch, 1), generator=generator).float() * 40,
                "done": terminated.clone(),
                "terminated": terminated,
            },
        },
        [seeds, batch],
    )


def train_both(seeds=3, updates=7):
    """The same data through a stack and through each seed's own fused update."""
    stack = StackedDDPG([seed_loss(s, action_l2=0.5)[1] for s in range(seeds)])
    singles = []
    for s in range(seeds):
        nets, loss = seed_loss(s, action_l2=0.5)
        singles.append(
            DDPGOptimizerStep(
                loss, obs_normalizer=nets.obs_normalizer, goal_normalizer=nets.goal_normalizer
            )
        )
    generator = torch.Generator().manual_seed(0)
    stacked_losses, single_losses = [], []
    for step in range(updates):
        batch = transitions(seeds, 16, generator)
        if step % 3 == 0:
            stack.update_normalizers(batch)
            for s, single in enumerate(singles):
                single.update_normalizers(batch[s])
        stacked_losses.append(stack.update(batch))
        single_losses.append(
            torch.stack([single.update(batch[s]) for s, single in enumerate(singles)])
        )
        if step % 2 == 1:
            stack.update_target()
            for single in singles:
                single.update_target()
    return stack, singles, stacked_losses, single_losses


def test_a_stack_trains_each_seed_as_its_own_fused_update_does_up_to_rounding():
    stack, singles, stacked_losses, single_losses = train_both()
    for got, expected in zip(stacked_losses, single_losses, strict=True):
        for key in ("loss_actor", "loss_value", "pred_value", "action_penalty", "target_value"):
            torch.testing.assert_close(got[key], expected[key], rtol=1e-5, atol=1e-5, msg=key)
    stack.export()
    for s, single in enumerate(singles):
        expected = single.loss_module.state_dict()
        got = stack.losses[s].state_dict()
        assert set(got) == set(expected)
        for key, value in expected.items():
            torch.testing.assert_close(got[key], value, rtol=1e-5, atol=1e-5, msg=(s, key))
        # The stack's own Adam moments are each seed's (Adam is element-wise).
        first_moment = single.critic_optimizer.state_dict()["state"][0]["exp_avg"]
        stacked_moment = stack.critic_optimizer.state_dict()["state"][0]["exp_avg"][s]
        torch.testing.assert_close(stacked_moment, first_moment, rtol=1e-4, atol=1e-7)
    # The updates moved the networks: the comparison is not between untouched copies.
    untouched = seed_loss(0)[1].state_dict()
    key = "value_network_params.module.mlp.0.weight"
    assert not torch.allclose(stack.losses[0].state_dict()[key], untouched[key])


def test_seeds_share_nothing_bit_for_bit():
    """Seed 2's data changes; seeds 0 and 1 give the same numbers to the last bit."""
    runs = []
    for scale in (1.0, -7.0):
        stack = StackedDDPG([seed_loss(s)[1] for s in range(3)])
        generator = torch.Generator().manual_seed(1)
        for _ in range(4):
            batch = transitions(3, 16, generator)
            batch[2] = batch[2].apply(lambda x, k=scale: x * k if x.is_floating_point() else ~x)
            stack.update_normalizers(batch)
            losses = stack.update(batch)
            stack.update_target()
        stack.export()
        runs.append((losses, [loss.state_dict() for loss in stack.losses]))
    (losses_a, states_a), (losses_b, states_b) = runs
    assert torch.equal(losses_a["loss_value"][:2], losses_b["loss_value"][:2])
    assert not torch.equal(losses_a["loss_value"][2], losses_b["loss_value"][2])
    for s in (0, 1):
        assert all(torch.equal(states_a[s][k], states_b[s][k]) for k in states_a[s]), s


def test_export_reaches_every_alias_of_a_seeds_networks():
    """TorchRL's loss keeps detached and target copies of the parameters: after an export the
    seed's loss-module path computes with the stacked values, and a single update continues."""
    stack, singles, *_ = train_both(seeds=2, updates=3)
    stack.export()
    batch = transitions(2, 8, torch.Generator().manual_seed(5))
    for s in range(2):
        via_forward = stack.losses[s](batch[s].clone())
        expected = singles[s].loss_module(batch[s].clone())
        for key in ("loss_actor", "loss_value", "target_value"):
            torch.testing.assert_close(via_forward[key], expected[key], rtol=1e-5, atol=1e-5)
    stacked_actions = stack.act(batch["observation"], batch["desired_goal"])
    single_action = stack.losses[1].actor_network.module(
        batch["observation"][1], batch["desired_goal"][1]
    )
    torch.testing.assert_close(stacked_actions[1], single_action, rtol=1e-6, atol=1e-6)


def test_state_dict_resumes_a_stack_exactly():
    stack = StackedDDPG([seed_loss(s)[1] for s in range(2)])
    generator = torch.Generator().manual_seed(2)
    for _ in range(3):
        stack.update(transitions(2, 8, generator))
    saved = stack.state_dict()
    rest = [transitions(2, 8, generator) for _ in range(3)]
    expected = [stack.update(batch)["loss_value"] for batch in rest]
    resumed = StackedDDPG([seed_loss(s + 10)[1] for s in range(2)])
    resumed.load_state_dict(saved)
    got = [resumed.update(batch)["loss_value"] for batch in rest]
    assert all(torch.equal(a, b) for a, b in zip(got, expected, strict=True))


def test_actor_module_acts_for_each_seeds_block_of_a_flat_batch():
    stack = StackedDDPG([seed_loss(s)[1] for s in range(3)])
    observation = torch.randn(3 * 4, OBS)
    goal = torch.randn(3 * 4, GOAL)
    td = stack.actor_module()(
        TensorDict(observation=observation, desired_goal=goal, batch_size=[12])
    )
    for s in range(3):
        rows = slice(4 * s, 4 * s + 4)
        single = stack.losses[s].actor_network.module(observation[rows], goal[rows])
        torch.testing.assert_close(td["action"][rows], single, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="a batch of 10 envs does not split into 3 seeds"):
        stack.actor_module()(
            TensorDict(observation=observation[:10], desired_goal=goal[:10], batch_size=[10])
        )


@pytest.mark.parametrize(
    ("second", "match"),
    [
        (lambda: seed_loss(1, gamma=0.9)[1], "gamma 0.9"),
        (lambda: seed_loss(1, action_l2=2.0)[1], "action_l2"),
        (lambda: seed_loss(1, reward_range=(0.0, 1.0))[1], "return bounds"),
        (lambda: seed_loss(1, loss_function="smooth_l1")[1], "'smooth_l1'"),
        (
            lambda: HERDDPGLoss(*make_actor_critic(OBS, GOAL, ACTION, hidden_sizes=(16, 16))[:2]),
            "a stack holds networks of one size",
        ),
        (
            lambda: HERDDPGLoss(*make_actor_critic(OBS, GOAL, ACTION, hidden_sizes=HIDDEN)[:2]),
            "action bounds",
        ),
    ],
)
def test_a_stack_of_unlike_seeds_is_refused(second, match):
    with pytest.raises(ValueError, match=match):
        StackedDDPG([seed_loss(0)[1], second()])


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="at least one seed"):
        StackedDDPG([])
    with pytest.raises(ValueError, match="polyak"):
        StackedDDPG([seed_loss(0)[1]], polyak=1.0)
    stack = StackedDDPG([seed_loss(0)[1], seed_loss(1)[1]])
    with pytest.raises(
        ValueError, match=r"\[seeds=2, batch\] transitions, got batch size \[3, 4\]"
    ):
        stack.update(transitions(3, 4, torch.Generator().manual_seed(0)))
    with pytest.raises(ValueError, match="clip=5.0; normalizers\\[0\\]"):
        StackedNormalizer([RunningNormalizer(2, clip=4.0), RunningNormalizer(2)])


def test_stacked_normalizer_keeps_each_seeds_statistics_as_the_single_one():
    singles = [RunningNormalizer(3), RunningNormalizer(3)]
    stacked = StackedNormalizer(singles)
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        x = 4 + 3 * torch.randn(2, 50, 3, generator=generator)
        stacked.update(x)
        for s, single in enumerate(singles):
            single.update(x[s])
    for s, single in enumerate(singles):
        torch.testing.assert_close(stacked.mean[s], single.mean)
        torch.testing.assert_close(stacked.std[s], single.std)
        assert stacked.count[s] == single.count == 150


def test_a_stacked_env_seeds_each_block_as_its_single_run():
    from torchrl_hgg import make_goal_env
    from torchrl_hgg.envs.tasks import env_id
    from torchrl_hgg.stacking import seed_blocks

    task = env_id("FetchPush", "interval")
    singles = [make_goal_env(task, num_envs=3, seed=seed) for seed in (0, 7)]
    stacked = make_goal_env(task, num_envs=6, seed=seed_blocks([0, 7], 3))
    for _ in range(2):  # the first reset and the next: the streams continue alike
        expected = torch.cat([env.reset()["desired_goal"] for env in singles])
        assert torch.equal(stacked.reset()["desired_goal"], expected)
    with pytest.raises(ValueError, match=r"one int per copy \(6\), got \[0, 1\]"):
        make_goal_env(task, num_envs=6, seed=[0, 1])
    for env in (*singles, stacked):
        env.close()


class TaggedProposer:
    """Proposes its own tag in every coordinate, and records the rows it was asked for."""

    def __init__(self, tag):
        from torchrl_hgg.pool import TrajectoryPool

        self.tag = tag
        self.asked = []
        self.pool = TrajectoryPool()

    def propose(self, initial_achieved_goal, desired_goal):
        self.asked.append(desired_goal.clone())
        return torch.full_like(desired_goal, self.tag)


def test_each_seed_proposes_for_and_pools_its_own_block_only():
    from torchrl.envs import TransformedEnv

    from torchrl_hgg import HGGTransform
    from torchrl_hgg.stacking import StackedProposers
    from torchrl_hgg.testing import make_point_env, point_reward_fn

    proposers = [TaggedProposer(0.25), TaggedProposer(-0.5)]
    env = TransformedEnv(
        make_point_env(num_envs=6, seed=0),
        HGGTransform(StackedProposers(proposers), point_reward_fn()),
    )
    rollout = env.rollout(20, break_when_any_done=False)
    first = rollout[:, 0]
    assert first["desired_goal"][:3].eq(0.25).all() and first["desired_goal"][3:].eq(-0.5).all()
    # Each proposer saw its own block's targets, in env order.
    torch.testing.assert_close(proposers[0].asked[0], first["target_goal"][:3])
    torch.testing.assert_close(proposers[1].asked[0], first["target_goal"][3:])
    # The episodes ended at the time limit: each went to its own seed's pool, tagged by its
    # first achieved goal.
    for proposer, rows in zip(proposers, (slice(0, 3), slice(3, 6)), strict=True):
        assert len(proposer.pool) == 3
        pooled = proposer.pool.trajectories()["achieved_goals"][:, 0]
        torch.testing.assert_close(pooled, first["achieved_goal"][rows])
    # A partial reset asks only the reset env's seed.
    td = env.reset()
    td["_reset"] = torch.tensor([False, False, False, False, True, False]).unsqueeze(-1)
    env.reset(td)
    assert [len(p.asked) for p in proposers] == [2, 3] and proposers[1].asked[-1].shape[0] == 1


def test_stacked_proposers_refuse_what_would_share_state():
    from torchrl_hgg.stacking import StackedProposers

    one = TaggedProposer(0.0)
    with pytest.raises(ValueError, match="a proposer of its own; one appears twice"):
        StackedProposers([one, one])
    shared = TaggedProposer(1.0)
    shared.pool = one.pool
    with pytest.raises(ValueError, match="two proposers share one"):
        StackedProposers([one, shared])
    with pytest.raises(ValueError, match="propose"):
        StackedProposers([one, object()])


def test_a_stack_resumes_exactly_from_its_seeds_own_states():
    """Each seed's checkpoint holds its slice alone; the slices rebuild the stack exactly."""
    stack = StackedDDPG([seed_loss(s)[1] for s in range(3)])
    generator = torch.Generator().manual_seed(4)
    for _ in range(2):
        batch = transitions(3, 8, generator)
        stack.update_normalizers(batch)
        stack.update(batch)
    per_seed = stack.seed_state_dicts()
    weight = per_seed[1]["layers"]["critic"][0][0]
    assert weight.untyped_storage().nbytes() == weight.numel() * weight.element_size()
    rest = [transitions(3, 8, generator) for _ in range(2)]
    expected = [stack.update(batch)["loss_actor"] for batch in rest]
    resumed = StackedDDPG([seed_loss(s + 20)[1] for s in range(3)])
    resumed.load_seed_state_dicts(per_seed)
    got = [resumed.update(batch)["loss_actor"] for batch in rest]
    assert all(torch.equal(a, b) for a, b in zip(got, expected, strict=True))
    with pytest.raises(ValueError, match="expected 3 seeds' states, got 2"):
        resumed.load_seed_state_dicts(per_seed[:2])
