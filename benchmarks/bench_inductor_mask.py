"""Inductor's CPU kernels that store a comparison's mask, against eager torch (an upstream report's reproducer).

Run: ``python benchmarks/bench_inductor_mask.py [--threads 1] [--iters 300] [--rounds 5]``.

Part 1: single kernels on a 256x256 float32 tensor, eager against ``torch.compile`` (default inductor settings, then
``cpp.simdlen=1``, inductor's scalar code): ``y <= 0`` (a ``bool`` store), the same cast to ``uint8``, ReLU with
its mask (what a ReLU network saves for its backward pass when its weights take no gradient), and
``where(y > 0, y, 0)`` (a float store, the control). Part 2: the step that hits it in TD3, an actor's loss through
a frozen critic (TD3's actor update: the critic's ReLU outputs are not needed for weight gradients, so
AOTAutograd's partitioner saves their 1-byte masks instead), against a critic regression whose weights take
gradients (the ReLU outputs are saved anyway, no mask is stored); 256x256 ReLU networks, minibatch 256, Hopper's
sizes; forward and backward, eager against compiled. Side by side in this process; medians of ``--rounds`` rounds
of ``--iters`` calls, in microseconds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch._inductor.config as inductor_config
from torch import nn

KERNELS = {
    "y <= 0 (bool)": lambda y: y <= 0,
    "(y <= 0).to(uint8)": lambda y: (y <= 0).to(torch.uint8),
    "relu(y), relu(y) <= 0": lambda y: (torch.relu(y), torch.relu(y) <= 0),
    "where(y > 0, y, 0) (float, control)": lambda y: torch.where(y > 0, y, 0.0),
}


def median_us(fn, iters: int, rounds: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        times.append((time.perf_counter() - t0) / iters * 1e6)
    return statistics.median(times)


def steps():
    """The two backward passes of part 2: (name, step) pairs."""
    torch.manual_seed(0)
    actor = nn.Sequential(nn.Linear(11, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 3), nn.Tanh())
    critic = nn.Sequential(nn.Linear(14, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))
    frozen = nn.Sequential(nn.Linear(14, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))
    frozen.requires_grad_(False)
    obs, action, target = torch.randn(256, 11), torch.rand(256, 3) * 2 - 1, torch.randn(256, 1)

    def critic_regression():
        loss = (critic(torch.cat([obs, action], -1)) - target).pow(2).mean()
        loss.backward()
        return loss.detach()

    def actor_through_frozen_critic():
        loss = -frozen(torch.cat([obs, actor(obs)], -1)).mean()
        loss.backward()
        return loss.detach()

    return {
        "critic regression, weights take gradients (no mask saved)": critic_regression,
        "actor loss through a frozen critic (masks saved)": actor_through_frozen_critic,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--iters", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    y = torch.randn(256, 256)
    print(f"torch {torch.__version__}, threads={args.threads}, vec ISA {torch._inductor.cpu_vec_isa.pick_vec_isa()}")
    print("\n| kernel (256x256 float32) | eager us | compiled us | compiled, simdlen=1 us | compiled / eager |")
    print("|---|---|---|---|---|")
    for name, fn in KERNELS.items():
        eager = median_us(lambda fn=fn: fn(y), args.iters, args.rounds)
        torch._dynamo.reset()
        compiled_fn = torch.compile(fn)
        compiled = median_us(lambda f=compiled_fn: f(y), args.iters, args.rounds)
        torch._dynamo.reset()
        with inductor_config.patch({"cpp.simdlen": 1}):
            scalar_fn = torch.compile(fn)
            scalar = median_us(lambda f=scalar_fn: f(y), args.iters, args.rounds)
        print(f"| {name} | {eager:.1f} | {compiled:.1f} | {scalar:.1f} | {compiled / eager:.2f}x |", flush=True)
    print("\n| forward + backward, 256x256 ReLU networks, minibatch 256 | eager us | compiled us | compiled / eager |")
    print("|---|---|---|---|")
    for name, step in steps().items():
        torch._dynamo.reset()
        compiled_step = torch.compile(step)
        eager = median_us(step, args.iters // 3, args.rounds)
        compiled = median_us(compiled_step, args.iters // 3, args.rounds)
        print(f"| {name} | {eager:.0f} | {compiled:.0f} | {compiled / eager:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
