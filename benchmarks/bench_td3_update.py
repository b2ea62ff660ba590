"""Where a TD3 update's time goes, and what TorchRL's own routes do about it (issue: training speed).

Run: ``python benchmarks/bench_td3_update.py [--threads 1] [--cycles 40] [--rounds 5]``.

One *cycle* is TD3's unit of work at ``policy_update_delay=2``: two critic updates and one actor update with its
target update, on minibatches of 256 from a replay buffer of Hopper-sized transitions (11-d observations, 3-d
actions, 256x256 networks). All variants run side by side in this process, interleaved in rounds, from the same
initial weights; the script prints the median time per cycle and the ratio to our training script's update:

* ``ours``: the eager update of ``scripts/train_td3.py`` (``TD3Update``: ``TD3Loss.value_loss`` / ``actor_loss``,
  ``deactivate_vmap=True``, two fused Adam optimisers (``optim.fused=true``), ``SoftUpdate``), replay sampling
  included;
* ``ours, compiled``: the same with ``TD3Update(compile=True)`` (``optim.compile_update=true``): each step under
  ``torch.compile`` with ``compile_settings(fullgraph=False)``, TensorDicts out of torch's pytree registry for each
  compiled call only (the eager variants between them run with the registry as a user's process has it);
* ``ours, critic compiled``: ``TD3Update(compile="critic")`` (``optim.compile_update=critic``, the default): the
  critic step compiled with inductor, the actor step captured by Dynamo and run with eager kernels
  (``benchmarks/bench_inductor_mask.py`` shows why the actor step loses with inductor);
* ``ours, captured``: ``TD3Update(compile="dynamo")``: both steps captured, eager kernels;
* ``ours, critic compiled, actor step eager``: ``compile="critic"`` with the actor step not captured (what it was
  before commit ``f05a09e``), to show what the capture of the actor step gives;
* ``ours, torch's default Adam``: the same with ``optim.fused=false`` (the per-parameter loop torch uses on a CPU);
* ``ours, vmap``: the same with ``TD3Loss``'s default ``deactivate_vmap=False``;
* ``sota compile``: TorchRL's sota ``td3.py`` route, ``compile_with_warmup(update, mode=None)`` over the same update
  (``torch.compile`` of loss, backward and optimiser steps). It runs in a child process of its own, next to a child
  that runs ``ours`` alone (both with torch's default Adam, as the sota script), back to back: an eager ``TD3Loss``
  call in the same process changes a tensordict global that the compiled graph guards on (``SUPPORTED_NODES``), so
  interleaving would recompile it every call;
* ``sampling only``: ``replay_buffer.sample()`` alone (what the update cannot go below);
* ``plain PyTorch``: the same networks and maths written against ``nn.Module``\\ s directly (the reference
  a TensorDict-free update reaches; not a route we take), with torch's default Adam (as SB3) and fused.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer

from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.training.td3_update import TD3Update

OBS, ACT, BATCH = 11, 3, 256


def make_buffer(size: int = 20_000) -> TensorDictReplayBuffer:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(size, OBS, generator=g)
    data = TensorDict(
        observation=obs,
        action=torch.rand(size, ACT, generator=g) * 2 - 1,
        next=TensorDict(
            observation=obs + 0.01 * torch.randn(size, OBS, generator=g),
            reward=torch.randn(size, 1, generator=g),
            done=torch.zeros(size, 1, dtype=torch.bool),
            terminated=torch.zeros(size, 1, dtype=torch.bool),
            batch_size=[size],
        ),
        batch_size=[size],
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(size), batch_size=BATCH)
    buffer.extend(data)
    return buffer


class TorchRLUpdate:
    """Our training script's update (:class:`~torchrl_multicalf.training.td3_update.TD3Update`), optionally
    compiled by it (``compile=True``) or the way TorchRL's sota script does it (``sota_compile=True``)."""

    def __init__(
        self,
        buffer,
        *,
        deactivate_vmap: bool = True,
        compile: bool | str = False,
        sota_compile: bool = False,
        fused: bool = True,
    ) -> None:
        torch.manual_seed(0)
        spec = Bounded(-1.0, 1.0, shape=(ACT,))
        actor = make_td3_actor(OBS, spec)
        loss, updater = make_td3_loss(actor, make_td3_qvalue(OBS, ACT), spec, deactivate_vmap=deactivate_vmap)
        kw = {"lr": 3e-4, "eps": 1e-4, "fused": fused}
        opt_actor = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), **kw)
        opt_critic = torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), **kw)
        self.update = TD3Update(loss, updater, opt_actor, opt_critic, compile=compile)
        self.buffer = buffer
        self.critic_step, self.actor_step = self.update.critic_step, self.update.actor_step
        if sota_compile:
            from torchrl._utils import compile_with_warmup

            step = compile_with_warmup(self._sota_update, mode=None, warmup=1)
            self.critic_step = lambda sample: step(sample, False)
            self.actor_step = lambda sample: step(sample, True)

    def _sota_update(self, sample, update_actor: bool):
        # the sota script's shape: one compiled function, the actor branch on a Python flag (guarded)
        q_loss = self.update._eager_critic_step(sample)
        if update_actor:
            self.update._eager_actor_step(sample)
        return q_loss

    def cycle(self) -> None:
        self.critic_step(self.buffer.sample())
        sample = self.buffer.sample()
        self.critic_step(sample)
        self.actor_step(sample)


def critic_only(buffer) -> TorchRLUpdate:
    """``compile="critic"`` with its actor step left eager instead of captured by Dynamo (what it was before
    commit ``f05a09e``): the critic step compiled with inductor, the actor step plain eager, called in the same
    ``_OutOfPytree`` scope."""
    runner = TorchRLUpdate(buffer, compile="critic")
    runner.update._actor = runner.update._eager_actor_step
    return runner


class PlainUpdate:
    """The same TD3 maths on plain modules (twin critics, target smoothing, delayed actor, polyak 0.995)."""

    def __init__(self, buffer, *, fused: bool = False) -> None:
        torch.manual_seed(0)

        def mlp(i, o):
            return nn.Sequential(nn.Linear(i, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, o))

        self.actor, self.q1, self.q2 = mlp(OBS, ACT), mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
        self.targets = [copy.deepcopy(m).requires_grad_(False) for m in (self.actor, self.q1, self.q2)]
        kw = {"lr": 3e-4, "eps": 1e-4, "fused": fused}
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), **kw)
        self.opt_critic = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], **kw)
        self.buffer = buffer

    def update(self, s, update_actor: bool) -> None:
        obs, act, nxt = s["observation"], s["action"], s["next"]
        with torch.no_grad():
            ta, tq1, tq2 = self.targets
            noise = (torch.randn_like(act) * 0.2).clamp(-0.5, 0.5)
            a2 = (torch.tanh(ta(nxt["observation"])) + noise).clamp(-1, 1)
            x2 = torch.cat([nxt["observation"], a2], -1)
            target = nxt["reward"] + 0.99 * (~nxt["terminated"]) * torch.minimum(tq1(x2), tq2(x2))
        x = torch.cat([obs, act], -1)
        q_loss = ((self.q1(x) - target) ** 2).mean() + ((self.q2(x) - target) ** 2).mean()
        q_loss.backward()
        self.opt_critic.step()
        self.opt_critic.zero_grad(set_to_none=True)
        if update_actor:
            a = torch.tanh(self.actor(obs))
            a_loss = -self.q1(torch.cat([obs, a], -1)).mean()
            a_loss.backward()
            self.opt_actor.step()
            self.opt_actor.zero_grad(set_to_none=True)
            with torch.no_grad():
                for src, dst in zip((self.actor, self.q1, self.q2), self.targets, strict=True):
                    for p, tp in zip(src.parameters(), dst.parameters(), strict=True):
                        tp.lerp_(p, 0.005)

    def cycle(self) -> None:
        self.update(self.buffer.sample(), False)
        self.update(self.buffer.sample(), True)


def interleaved_ms(variants: dict, calls: int, rounds: int) -> dict[str, float]:
    """Median ms per call of each variant, called ``calls`` times per round, the variants interleaved in rounds."""
    for fn in variants.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            times[name].append((time.perf_counter() - t0) / calls * 1e3)
    return {k: statistics.median(v) for k, v in times.items()}


def run_alone(name: str, cycles: int, rounds: int) -> tuple[float, float]:
    """``(median ms per cycle, compile seconds)`` of one variant in this process, nothing else run."""
    buffer = make_buffer()
    # both with torch's default Adam, as TorchRL's sota script builds it
    runner = TorchRLUpdate(buffer, sota_compile=name == "sota compile", fused=False)
    t0 = time.perf_counter()
    for _ in range(3):  # the warm-up call, then the compiling calls (both update_actor values)
        runner.cycle()
    first = time.perf_counter() - t0
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(cycles):
            runner.cycle()
        times.append((time.perf_counter() - t0) / cycles * 1e3)
    return statistics.median(times), first


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cycles", type=int, default=40, help="cycles per variant per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--skip-compile", action="store_true")
    parser.add_argument("--alone", choices=["ours", "sota compile"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.alone:
        ms, first = run_alone(args.alone, args.cycles, args.rounds)
        print(f"{ms} {first}")
        return
    buffer = make_buffer()
    variants = {
        "ours": TorchRLUpdate(buffer).cycle,
        "ours, compiled (TD3Update(compile=True))": TorchRLUpdate(buffer, compile=True).cycle,
        'ours, critic compiled (TD3Update(compile="critic"))': TorchRLUpdate(buffer, compile="critic").cycle,
        'ours, captured (TD3Update(compile="dynamo"))': TorchRLUpdate(buffer, compile="dynamo").cycle,
        'ours, critic compiled, actor step eager (compile="critic" before f05a09e)': critic_only(buffer).cycle,
        "ours, torch's default Adam (not fused)": TorchRLUpdate(buffer, fused=False).cycle,
        "ours, vmap": TorchRLUpdate(buffer, deactivate_vmap=False).cycle,
        "sampling only": lambda: (buffer.sample(), buffer.sample()),
        "plain PyTorch (default Adam, as SB3)": PlainUpdate(buffer).cycle,
        "plain PyTorch, fused Adam": PlainUpdate(buffer, fused=True).cycle,
    }
    med = interleaved_ms(variants, args.cycles, args.rounds)
    print(f"torch {torch.__version__}, threads={args.threads}, {args.cycles} cycles x {args.rounds} rounds")
    print("| variant | ms per cycle (2 critic + 1 actor update) | / ours |\n|---|---|---|")
    for name, ms in med.items():
        print(f"| {name} | {ms:.1f} | {ms / med['ours']:.2f}x |")
    # each compiled step should compile once: a step that compiled again on every call would stop at Dynamo's
    # recompile limit (a warning on stderr) and then run eagerly, timed above as if compiled
    print(f"Dynamo compiled {torch._dynamo.utils.counters['frames']['ok']} frames in this process")
    if not args.skip_compile:
        import subprocess
        import sys

        alone = {}
        for name in ("ours", "sota compile"):
            cmd = [sys.executable, __file__, "--alone", name, "--threads", str(args.threads)]
            cmd += ["--cycles", str(args.cycles), "--rounds", str(args.rounds)]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.split()
            alone[name] = (float(out[-2]), float(out[-1]))
        (ours, _), (comp, first) = alone["ours"], alone["sota compile"]
        print(
            f"\nEach alone in its own process, back to back: ours {ours:.1f} ms, sota compile {comp:.1f} ms per cycle "
            f"({comp / ours:.2f}x; its first 3 cycles, compiling, took {first:.0f} s)"
        )


if __name__ == "__main__":
    main()
