"""One DDPG + HER update: the loss-module and fused paths, and a matmul floor.

Fetch sizes (observation 25, goal 3, action 4), actor and critic 3x256, a
minibatch of 256. Both updaters start from the same parameters and update on
the same minibatch; their timings are interleaved in blocks within this one
process (medians over blocks), first on one thread, then on two. The floor is
the time of the update's own matrix products (same shapes, plain ``torch.mm``)
and of one dense square product with the same FLOP count: forward and
backward of a linear layer cost ``3 x 2*B*in*out`` (no input gradient for the
first layer of a network fed by data), the critic on the policy action needs
input gradients only (``2 x``), and the target actor and critic are forwards.
Also times the two Adam steps alone (per-tensor loop vs fused kernel).

With ``--compile``, times the fused path with its loss computation wrapped in
``torch.compile`` (inductor), compile time included, under the separate key
"ddpg_update_compiled".

Prints the figures and merges them under "ddpg_update" into
benchmarks/results.json.

Run: .venv/bin/python benchmarks/ddpg_update.py [--compile]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from results_file import merge_results  # noqa: E402
from tensordict import TensorDict

from torchrl_hgg.loss import HERDDPGLoss
from torchrl_hgg.networks import make_actor_critic
from torchrl_hgg.optimizer_step import DDPGOptimizerStep, UpdateImplementation

OBS, GOAL, ACTION, HIDDEN, BATCH = 25, 3, 4, (256, 256, 256), 256
BLOCKS, PER_BLOCK = 30, 5
BLOCKS_2_THREADS = 10  # two threads contend with whatever else runs: fewer, slower blocks


def fetch_batch(gen: torch.Generator) -> TensorDict:
    flags = torch.zeros(BATCH, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(BATCH, OBS, generator=gen),
            "desired_goal": torch.randn(BATCH, GOAL, generator=gen),
            "action": torch.rand(BATCH, ACTION, generator=gen) * 2 - 1,
            "next": {
                "observation": torch.randn(BATCH, OBS, generator=gen),
                "desired_goal": torch.randn(BATCH, GOAL, generator=gen),
                "reward": -torch.randint(0, 2, (BATCH, 1), generator=gen).float(),
                "done": flags,
                "terminated": flags.clone(),
            },
        },
        batch_size=[BATCH],
    )


def make_updater(implementation) -> DDPGOptimizerStep:
    torch.manual_seed(0)
    nets = make_actor_critic(OBS, GOAL, ACTION, hidden_sizes=HIDDEN)
    nets.obs_normalizer.update(1 + 2 * torch.randn(10_000, OBS))
    nets.goal_normalizer.update(torch.randn(10_000, GOAL))
    return DDPGOptimizerStep(
        HERDDPGLoss(nets.actor, nets.critic),
        obs_normalizer=nets.obs_normalizer,
        goal_normalizer=nets.goal_normalizer,
        implementation=implementation,
    )


def layer_shapes(in_features: int, out_features: int) -> list[tuple[int, int]]:
    sizes = [in_features, *HIDDEN, out_features]
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def update_matmuls() -> list[tuple[int, int, int]]:
    """``(m, k, n)`` of every matrix product of one update."""
    actor = layer_shapes(OBS + GOAL, ACTION)
    critic = layer_shapes(OBS + GOAL + ACTION, 1)
    products = []
    for layers in (actor, critic, actor, critic, critic):  # forwards
        products += [(BATCH, i, o) for i, o in layers]
    for layers in (actor, critic):  # weight and input gradients of the trained nets
        products += [(i, BATCH, o) for i, o in layers]
        products += [(BATCH, o, i) for i, o in layers[1:]]
    products += [(BATCH, o, i) for i, o in critic]  # critic on the policy action: inputs only
    return products


def blocks_ms(fns: dict, blocks: int = BLOCKS, per_block: int = PER_BLOCK) -> dict[str, float]:
    """Median over interleaved blocks of the mean time per call, in ms."""
    times = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(blocks):
        for name, fn in fns.items():
            start = time.perf_counter()
            for _ in range(per_block):
                fn()
            times[name].append((time.perf_counter() - start) / per_block)
    return {name: 1e3 * statistics.median(values) for name, values in times.items()}


def matmul_floor(products) -> tuple[float, float, float]:
    gen = torch.Generator().manual_seed(1)
    pairs = [
        (torch.randn(m, k, generator=gen), torch.randn(k, n, generator=gen)) for m, k, n in products
    ]
    flops = sum(2 * m * k * n for m, k, n in products)
    side = round((flops / 2) ** (1 / 3))
    a, b = torch.randn(side, side, generator=gen), torch.randn(side, side, generator=gen)

    def same_shapes():
        for x, y in pairs:
            torch.mm(x, y)

    times = blocks_ms({"shapes": same_shapes, "dense": lambda: torch.mm(a, b)})
    return flops, times["shapes"], times["dense"]


def adam_ms(updater: DDPGOptimizerStep, batch: TensorDict) -> float:
    updater.update(batch)  # leaves gradients in place

    def step():
        updater.critic_optimizer.step()
        updater.actor_optimizer.step()

    return blocks_ms({"adam": step})["adam"]


def time_updates(batch: TensorDict, threads: int, blocks: int) -> dict[str, float]:
    torch.set_num_threads(threads)
    updaters = {impl.value: make_updater(impl) for impl in UpdateImplementation}
    fns = {name: (lambda u=u: u.update(batch)) for name, u in updaters.items()}
    return blocks_ms(fns, blocks=blocks)


def compiled_update(updater: DDPGOptimizerStep):
    """The fused update with its losses in one ``torch.compile``d graph.

    A compiled graph is one autograd node, so the actor loss cannot be
    back-propagated to the actor alone: like the loss module, this candidate
    evaluates the critic on the policy action with detached parameters and
    back-propagates the sum of the losses.
    """
    loss = updater.loss_module
    actor, critic, target_actor, target_critic = loss.direct_networks()
    gamma, (low, high) = loss.value_estimator.gamma, loss.return_bounds

    @torch.compile
    def losses(obs, goal, action, next_obs, next_goal, reward, terminated):
        with torch.no_grad():
            next_value = target_critic(next_obs, next_goal, target_actor(next_obs, next_goal))
            target = (reward + gamma * (~terminated).int() * next_value).squeeze(-1)
            target = target.clamp(low, high)
        loss_value = (critic(obs, goal, action).squeeze(-1) - target).square().mean()
        policy_action = actor(obs, goal)
        detached = {name: p.detach() for name, p in critic.named_parameters()}
        policy_value = torch.func.functional_call(critic, detached, (obs, goal, policy_action))
        penalty = ((policy_action - loss.action_loc) / loss.action_scale).square().mean()
        return (-policy_value.squeeze(-1)).mean() + loss.action_l2 * penalty, loss_value

    keys = ["observation", "desired_goal", "action", ("next", "observation")]
    keys += [("next", "desired_goal"), ("next", "reward"), ("next", "terminated")]

    def update(batch):
        updater.actor_optimizer.zero_grad(set_to_none=True)
        updater.critic_optimizer.zero_grad(set_to_none=True)
        loss_actor, loss_value = losses(*(batch.get(key) for key in keys))
        (loss_actor + loss_value).backward()
        updater.critic_optimizer.step()
        updater.actor_optimizer.step()
        return loss_actor.detach(), loss_value.detach()

    return update


def compiled_figures(batch: TensorDict) -> dict:
    torch.set_num_threads(1)
    eager, reference = make_updater("fused"), make_updater("loss_module")
    compiled = compiled_update(make_updater("fused"))
    start = time.perf_counter()
    compiled(batch)
    compile_s = time.perf_counter() - start
    reference.update(batch)
    diffs = []
    for _ in range(3):
        expected, (_, got) = reference.update(batch), compiled(batch)
        diffs.append(float((expected["loss_value"] - got).abs()))
    times = blocks_ms({"fused": lambda: eager.update(batch), "compiled": lambda: compiled(batch)})
    return {
        "compile_s": round(compile_s, 1),
        "fused_ms": round(times["fused"], 3),
        "compiled_ms": round(times["compiled"], 3),
        "compiled_over_fused": round(times["compiled"] / times["fused"], 3),
        "max_loss_value_diff_vs_loss_module": max(diffs),
        "threads": 1,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compile", action="store_true", help="also time torch.compile")
    args = parser.parse_args()
    torch.set_num_threads(1)
    batch = fetch_batch(torch.Generator().manual_seed(0))
    one = time_updates(batch, threads=1, blocks=BLOCKS)
    two = time_updates(batch, threads=2, blocks=BLOCKS_2_THREADS)
    torch.set_num_threads(1)
    flops, shapes_ms, dense_ms = matmul_floor(update_matmuls())
    adam_loop = adam_ms(make_updater("loss_module"), batch)
    adam_fused = adam_ms(make_updater("fused"), batch)
    ref, fused = one["loss_module"], one["fused"]
    print(
        f"DDPG update, batch {BATCH}, 3x256, Fetch sizes (median of {BLOCKS} blocks of {PER_BLOCK}):"
    )
    print(
        f"  1 thread : loss_module {ref:7.3f} ms   fused {fused:7.3f} ms"
        f"   speed-up fused {ref / fused:.2f}x"
    )
    print(
        f"  2 threads: loss_module {two['loss_module']:7.3f} ms   fused {two['fused']:7.3f} ms"
        f"   (2 threads / 1 thread: fused {two['fused'] / fused:.2f})"
    )
    print(f"  FLOPs per update {flops / 1e6:.1f} M:")
    print(
        f"    the update's matmuls alone  {shapes_ms:7.3f} ms ({flops / shapes_ms / 1e6:.0f} GFLOP/s)"
    )
    print(
        f"    one dense matmul, same FLOPs {dense_ms:7.3f} ms ({flops / dense_ms / 1e6:.0f} GFLOP/s)"
    )
    print(
        f"    fused / matmuls alone {fused / shapes_ms:.2f}, loss_module / matmuls "
        f"{ref / shapes_ms:.2f}; fused / dense matmul {fused / dense_ms:.2f}"
    )
    print(
        f"  Adam steps of actor + critic: per-tensor loop {adam_loop:.3f} ms, fused {adam_fused:.3f} ms"
    )
    data = {}
    data["ddpg_update"] = {
        "batch_size": BATCH,
        "mlp": "3x256 ReLU",
        "obs_dim": OBS,
        "goal_dim": GOAL,
        "action_dim": ACTION,
        "blocks": BLOCKS,
        "blocks_2_threads": BLOCKS_2_THREADS,
        "updates_per_block": PER_BLOCK,
        "loss_module_ms": round(ref, 3),
        "fused_ms": round(fused, 3),
        "speedup_fused": round(ref / fused, 2),
        "loss_module_2_threads_ms": round(two["loss_module"], 3),
        "fused_2_threads_ms": round(two["fused"], 3),
        "fused_2_over_1_threads": round(two["fused"] / fused, 2),
        "update_mflop": round(flops / 1e6, 1),
        "update_matmuls_ms": round(shapes_ms, 3),
        "dense_matmul_same_flops_ms": round(dense_ms, 3),
        "fused_over_update_matmuls": round(fused / shapes_ms, 2),
        "loss_module_over_update_matmuls": round(ref / shapes_ms, 2),
        "fused_over_dense_matmul": round(fused / dense_ms, 2),
        "adam_loop_ms": round(adam_loop, 3),
        "adam_fused_ms": round(adam_fused, 3),
        "threads": 1,
    }
    if args.compile:
        data["ddpg_update_compiled"] = compiled = compiled_figures(batch)
        print(
            f"  torch.compile: {compiled['compile_s']} s to compile; {compiled['compiled_ms']} ms"
            f" vs eager fused {compiled['fused_ms']} ms ({compiled['compiled_over_fused']}x)"
        )
    merge_results(data)


if __name__ == "__main__":
    main()
