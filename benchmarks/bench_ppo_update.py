"""A PPO gradient step, eager against compiled (issue: training speed).

Run: ``python benchmarks/bench_ppo_update.py [--threads 1] [--steps 64] [--rounds 5]``.

The step is :class:`~torchrl_multicalf.training.ppo_update.PPOUpdate`'s, as ``scripts/train_ppo.py`` runs it
320 times per 2,048-frame batch: ``ClipPPOLoss`` on a minibatch of 64 from a Hopper-v5 rollout of the
shipped architecture (64x64 tanh actor and value), backward, the gradient-norm clip at 0.5 and Adam. Variants, side
by side in this process, interleaved in rounds, from the same initial weights: ``eager`` (``compile=False``),
``compiled`` (``compile=True``, ``optim.compile_update=true``, the default) and ``eager`` again (drift check), plus
the replay sampling alone and the eager GAE of the whole batch (the script runs it once per epoch), vectorised (what
``make_ppo_loss`` builds) against TorchRL's loop over time steps. Prints the median time per step and the ratio to the
first eager variant.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives.value import GAE

from torchrl_multicalf.agents import make_ppo_actor, make_ppo_loss, make_ppo_value
from torchrl_multicalf.envs.gym_factory import make_gym_env
from torchrl_multicalf.training.ppo_update import PPOUpdate

FRAMES, MINIBATCH = 2048, 64


def build(spec, compile: bool) -> PPOUpdate:
    torch.manual_seed(0)
    net = {"hidden_sizes": (64, 64), "activation": "tanh"}
    loss, gae = make_ppo_loss(make_ppo_actor(11, spec, **net), make_ppo_value(11, **net))
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4, eps=1e-5)
    return PPOUpdate(loss, opt, gae, max_grad_norm=0.5, compile=compile)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=64, help="steps per variant per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    env = make_gym_env("Hopper-v5", num_envs=1, max_episode_steps=1000, seed=0)
    spec = env.action_spec_unbatched
    collecting = build(spec, False)
    with torch.no_grad():
        batch = env.rollout(FRAMES, collecting.loss.actor_network, break_when_any_done=False).reshape(-1)
    batch = collecting.estimate(batch)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(FRAMES), sampler=SamplerWithoutReplacement(), batch_size=MINIBATCH
    )
    buffer.extend(batch)
    variants = {
        "eager (compile=False)": build(spec, False),
        "compiled (compile=True)": build(spec, True),
        "eager again": build(spec, False),
    }
    t0 = time.perf_counter()
    variants["compiled (compile=True)"](buffer.sample())
    compile_s = time.perf_counter() - t0
    for step in variants.values():
        for _ in range(3):
            step(buffer.sample())
    times: dict[str, list[float]] = {k: [] for k in variants}
    loop_gae = GAE(gamma=0.99, lmbda=0.95, value_network=collecting.loss.critic_network, vectorized=False)
    with torch.no_grad():
        torch.testing.assert_close(loop_gae(batch.clone())["advantage"], batch["advantage"], rtol=0, atol=1e-4)
    sampling, gae, gae_loop = [], [], []
    for _ in range(args.rounds):
        for name, step in variants.items():
            t0 = time.perf_counter()
            for _ in range(args.steps):
                step(buffer.sample())
            times[name].append((time.perf_counter() - t0) / args.steps * 1e3)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            buffer.sample()
        sampling.append((time.perf_counter() - t0) / args.steps * 1e3)
        t0 = time.perf_counter()
        collecting.estimate(batch)
        gae.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        with torch.no_grad():
            loop_gae(batch)
        gae_loop.append((time.perf_counter() - t0) * 1e3)
    med = {k: statistics.median(v) for k, v in times.items()}
    base = med["eager (compile=False)"]
    print(f"torch {torch.__version__}, threads={args.threads}, {args.steps} steps x {args.rounds} rounds")
    print("| variant | ms per step (minibatch 64, sampling included) | / eager |\n|---|---|---|")
    for name, ms in med.items():
        print(f"| {name} | {ms:.2f} | {ms / base:.2f}x |")
    print(f"| replay sampling alone | {statistics.median(sampling):.2f} | {statistics.median(sampling) / base:.2f}x |")
    vec, loop = statistics.median(gae), statistics.median(gae_loop)
    print(f"\nGAE of the {FRAMES}-frame batch (eager, once per epoch): vectorised {vec:.1f} ms, loop {loop:.1f} ms")
    print(f"first compiled call (compiling): {compile_s:.1f} s")


if __name__ == "__main__":
    main()
