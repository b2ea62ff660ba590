"""What ``TD3Loss.actor_loss`` pays for evaluating every critic: its actor step with two critics against one.

Run: ``python benchmarks/bench_td3_actor_critics.py [--threads 1] [--steps 40] [--rounds 7]``.

TorchRL 0.14's ``TD3Loss.actor_loss`` runs all ``num_qvalue_nets`` critics forward (and backward, to the action)
and keeps the first one's value (``loss_actor = -(state_action_value_actor[0])``), so with TD3's twin critics the
second one's work is discarded. This script times the actor step (``actor_loss``, backward, fused Adam) of
``TD3Loss(num_qvalue_nets=2)`` against the same step of ``TD3Loss(num_qvalue_nets=1)``, which computes the same
loss and gradients (its one critic is the first), side by side in this process, interleaved in rounds, on
minibatches of 256 Hopper-sized transitions (``bench_td3_update.make_buffer``) with 256x256 networks. The
difference is what evaluating only the first critic there would save; a reproducer for an upstream report, not a
route this package takes (it keeps TorchRL's loss as it is).
"""

from __future__ import annotations

import argparse

import torch
from bench_td3_update import ACT, OBS, interleaved_ms, make_buffer
from torchrl.data import Bounded
from torchrl.objectives import TD3Loss

from torchrl_multicalf.agents import make_td3_actor, make_td3_qvalue


def actor_step(buffer, num_qvalue_nets: int):
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(ACT,))
    loss = TD3Loss(
        actor_network=make_td3_actor(OBS, spec),
        qvalue_network=make_td3_qvalue(OBS, ACT),
        action_spec=spec,
        num_qvalue_nets=num_qvalue_nets,
        deactivate_vmap=True,
    )
    opt = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=3e-4, eps=1e-4, fused=True)

    def step() -> torch.Tensor:
        value, _ = loss.actor_loss(buffer.sample())
        value.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        return value.detach()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40, help="actor steps per variant per round")
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    buffer = make_buffer()
    variants = {
        "TD3Loss(num_qvalue_nets=2), as TD3 trains": actor_step(buffer, 2),
        "TD3Loss(num_qvalue_nets=1), the first critic only": actor_step(buffer, 1),
    }
    med = interleaved_ms(variants, args.steps, args.rounds)
    base = next(iter(med.values()))
    print(f"torch {torch.__version__}, threads={args.threads}, {args.steps} steps x {args.rounds} rounds, batch 256")
    print("\n| actor step (actor_loss, backward, fused Adam) | ms | / two critics |\n|---|---|---|")
    for name, ms in med.items():
        print(f"| {name} | {ms:.2f} | {ms / base:.2f}x |")


if __name__ == "__main__":
    main()
