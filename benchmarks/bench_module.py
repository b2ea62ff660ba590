"""Per-step cost of MultiCALFModule against calling its four networks as plain nn.Modules.

Run: ``python benchmarks/bench_module.py [--threads 1] [--iters 2000]``. All variants run
side by side in this process, interleaved in rounds, and the script prints the median per-step
time of each and the ratios for batch sizes 1 and 64: the bare networks, the four TensorDict
modules called one after the other, MultiCALFModule with ``fast_path=False`` (it calls those
modules) and with its default fast path (the branches replayed as tensor programs).
Networks are the Hopper shapes of the shipped agents (TD3 256x256 actor and twin critics, PPO
64x64 actor and value with observation normalisation), randomly initialised.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Bounded
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents import make_ppo_actor, make_ppo_value, make_td3_actor, make_td3_qvalue
from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer
from torchrl_multicalf.keys import state_specs
from torchrl_multicalf.modules import TwinQValue

OBS, ACT = 11, 3


def build():
    spec = Bounded(-1.0, 1.0, shape=(ACT,))
    td3_actor = make_td3_actor(OBS, spec)
    critics = [make_td3_qvalue(OBS, ACT) for _ in range(2)]
    norm = dict(loc=torch.zeros(OBS), scale=torch.ones(OBS))
    ppo_actor = make_ppo_actor(OBS, spec, observation_key="observation_normalized")
    ppo_value = make_ppo_value(OBS, observation_key="observation_normalized")
    branches = (
        td3_actor,
        TwinQValue(critics),
        TensorDictSequential(ObservationNormalizer(**norm), ppo_actor),
        TensorDictSequential(ObservationNormalizer(**norm), ppo_value, selected_out_keys=["state_value"]),
    )
    module = MultiCALFModule(*branches)
    slow = MultiCALFModule(*branches, fast_path=False)
    assert module.fast_path == {"base": True, "alt": True}, module.fast_path_declined
    td3_mlp = td3_actor[0].module
    q_mlps = [c.module for c in critics]
    ppo_mlp = ppo_actor.module[0].module[0]  # Sequential(MLP, scale)
    v_mlp = ppo_value.module

    def bare(obs):
        a_b = torch.tanh(td3_mlp(obs))
        x = torch.cat([a_b, obs], -1)
        q = torch.minimum(q_mlps[0](x), q_mlps[1](x))
        n = ((obs - norm["loc"]) / norm["scale"]).clamp(-10, 10)
        a_a = torch.tanh(ppo_mlp(n)[0])
        v = v_mlp(n)
        return a_b, q, a_a, v

    def wrapped(td):
        """The same four TensorDictModules, called one after the other with no switching logic."""
        b = module.base_value(module.base_actor(td.select("observation")))
        a = module.alt_value(module.alt_actor(td.select("observation")))
        return b, a

    return module, slow, bare, wrapped


def make_td(batch: int) -> TensorDict:
    shape = (batch, 1)
    state = TensorDict({k: s.zero().expand(*shape).clone() for k, s in state_specs().items()}, batch_size=[batch])
    return TensorDict(
        observation=torch.randn(batch, OBS),
        is_init=torch.zeros(shape, dtype=torch.bool),
        multicalf=state,
        batch_size=[batch],
    )


def time_it(fn, iters: int) -> float:
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - t0) / iters


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--iters", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    module, slow, bare, wrapped = build()
    print(f"torch {torch.__version__}, threads={args.threads}, iters={args.iters}, rounds={args.rounds}")
    print(
        f"{'batch':>5} {'bare nets (us)':>14} {'TD modules (us)':>15} {'fast_path=False (us)':>20} "
        f"{'MultiCALF (us)':>14} {'False/bare':>10} {'MultiCALF/bare':>14} {'MultiCALF/TD modules':>20}"
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for batch in (1, 64):
            td = make_td(batch)
            obs = td["observation"]
            for _ in range(50):
                module(td.clone(False))
                slow(td.clone(False))
                wrapped(td)
                bare(obs)
            times: dict[str, list[float]] = {"bare": [], "wrapped": [], "slow": [], "module": []}
            for _ in range(args.rounds):
                times["bare"].append(time_it(lambda obs=obs: bare(obs), args.iters))
                times["wrapped"].append(time_it(lambda td=td: wrapped(td), args.iters))
                times["slow"].append(time_it(lambda td=td: slow(td.clone(False)), args.iters))
                times["module"].append(time_it(lambda td=td: module(td.clone(False)), args.iters))
            b, w, sl, m = (statistics.median(times[k]) * 1e6 for k in ("bare", "wrapped", "slow", "module"))
            print(
                f"{batch:>5} {b:>14.1f} {w:>15.1f} {sl:>20.1f} {m:>14.1f} {sl / b:>10.2f} {m / b:>14.2f} {m / w:>20.2f}"
            )


if __name__ == "__main__":
    main()
