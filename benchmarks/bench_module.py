"""Per-step cost of a Multi-CALF policy: eager, compiled, exported and AOTInductor, against its four networks.

Run: ``python benchmarks/bench_module.py [--threads 1] [--iters 500] [--rounds 5] [--rollout-steps 2000]``.

Part 1 (policy step). For batch 1 and 64, under ``DETERMINISTIC`` and ``RANDOM``, all variants run
side by side in this process, interleaved in rounds, and the script prints the median time per step
and the ratios against two baselines: the four networks of the shipped Hopper pair called as plain
``nn.Module``\\ s (TD3 actor, twin critics, PPO actor and value with the observation normalisation;
under ``RANDOM`` the PPO action is sampled) and the same four TensorDict modules called one after
the other. Variants: ``MultiCALFModule`` eager (with ``seed=0``, the counter-based coins, and with the
default global-RNG coins), ``torch.compile(policy, fullgraph=True)`` (all of
Dynamo's guards), ``compile_policy(policy)`` (the lean guards of ``policy_guard_filter`` and inductor's C++ wrapper),
``compile_policy(policy, options={"cpp_wrapper": False})`` (the same with inductor's default Python wrapper),
``export_policy``'s program run through ``ExportedProgram.module()``, and its AOTInductor package.
Each (mode, batch) cell starts from ``torch._dynamo.reset()``, so each compiled variant holds only
its own entries, as in a collector (one batch shape, one exploration type). Each policy variant is
called again and again on its own input, which from the second call on holds the entries the policy
writes (as in a rollout): no copy of the input is timed with the step.

Part 2 (rollout). ``env.rollout`` frames/s on Hopper-v5 of Multi-CALF (eager, compiled,
``compile_policy``, and ``compile_policy`` of a module that writes only the ``use_base`` diagnostic)
against the TD3 actor alone, batch 1 and 8, deterministic.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import MultiCALFModule, compile_policy, export_policy
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.keys import STATE_KEYS, state_specs

ROOT = Path(__file__).resolve().parents[1]
MODES = {"DETERMINISTIC": ExplorationType.DETERMINISTIC, "RANDOM": ExplorationType.RANDOM}


def build():
    base = load_td3(ROOT / "checkpoints/hopper-v5/td3.pt")
    alt = load_ppo(ROOT / "checkpoints/hopper-v5/ppo.pt")
    policy = MultiCALFModule(*base, *alt, seed=0)
    # the module's default coins (the global RNG) for one more eager column, and a policy writing one diagnostic
    # instead of all nine (fewer entries for the env to carry) for one more rollout column
    default_coins = MultiCALFModule(*base, *alt)
    use_base_only = MultiCALFModule(*base, *alt, seed=0, diagnostics=("use_base",))
    td3_mlp = base[0][0].module
    q_mlps = [c.module for c in base[1].qvalue_networks]
    norm = alt[0][0]
    ppo_net = alt[0][1].module[0].module  # Sequential(MLP, scale head)
    v_mlp = alt[1][1].module

    def bare(obs, random: bool):
        a_b = torch.tanh(td3_mlp(obs))  # Hopper's action bounds are [-1, 1]
        x = torch.cat([a_b, obs], -1)
        q = torch.minimum(q_mlps[0](x), q_mlps[1](x))
        n = ((obs - norm.loc) / norm.scale).clamp(-norm.clip, norm.clip)
        loc, scale = ppo_net(n)
        a_a = torch.tanh(loc + scale * torch.randn_like(loc) if random else loc)
        return a_b, q, a_a, v_mlp(n)

    def wrapped(td):
        """The four TensorDict modules, one after the other, no switching logic."""
        b = policy.base_value(policy.base_actor(td.select("observation")))
        a = policy.alt_value(policy.alt_actor(td.select("observation")))
        return b, a

    return policy, default_coins, use_base_only, bare, wrapped, base[0]


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def make_td(batch: int) -> TensorDict:
    shape = (batch, 1)
    state = TensorDict({k: s.zero().expand(*shape).clone() for k, s in state_specs().items()}, batch_size=[batch])
    return TensorDict(
        observation=torch.randn(batch, 11),
        is_init=torch.zeros(shape, dtype=torch.bool),
        multicalf=state,
        batch_size=[batch],
    )


def time_it(fn, iters: int) -> float:
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - t0) / iters


def policy_steps(args, policy, default_coins, bare, wrapped) -> None:
    from torch._inductor import aoti_load_package

    print("\n## Policy step (median us per step; ratios against the bare networks and the TD modules)")
    header = ["mode", "batch", "bare", "TD mods", "eager", "eager (global RNG)", "compiled", "compile_policy"]
    header += ["Python wrapper", "exported", "AOTI", "eager/bare", "compiled/bare", "compile_policy/bare"]
    header += ["Python wrapper/bare", "exported/bare", "AOTI/bare", "eager/TD mods", "eager (global RNG)/TD mods"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    tmp = Path(tempfile.mkdtemp())
    for mode_name, mode in MODES.items():
        for batch in (1, 64):
            # one compiled entry per variant, as in a collector (one batch shape, one exploration type)
            torch._dynamo.reset()
            compiled = torch.compile(policy, fullgraph=True)
            lean = compile_policy(policy)
            lean_py = compile_policy(policy, options={"cpp_wrapper": False})
            td = make_td(batch)
            obs = td["observation"]
            prog_path = export_policy(
                policy,
                obs,
                tmp / f"p{batch}{mode_name}.pt2",
                exploration_type=mode,
                aoti_package_path=tmp / f"a{batch}{mode_name}.pt2",
            )
            program = torch.export.load(prog_path).module()
            package = aoti_load_package(str(tmp / f"a{batch}{mode_name}.pt2"))
            state = [td["multicalf", k].contiguous() for k in STATE_KEYS]
            inputs = (obs.contiguous(), td["is_init"].contiguous(), torch.rand(batch, 1), *state)
            random = mode is ExplorationType.RANDOM
            # each variant gets its own input, called again and again: from the second call on it holds the entries
            # the policy writes, as in a rollout (step_mdp keeps them), so no copy is timed with the step
            tds = {name: td.clone() for name in ("eager", "eager_rng", "compiled", "lean", "lean_py")}
            fns = {
                "bare": lambda obs=obs, random=random: bare(obs, random),
                "wrapped": lambda td=td: wrapped(td),
                "eager": lambda td=tds["eager"]: policy(td),
                "eager_rng": lambda td=tds["eager_rng"]: default_coins(td),
                "compiled": lambda td=tds["compiled"], c=compiled: c(td),
                "lean": lambda td=tds["lean"], c=lean: c(td),
                "lean_py": lambda td=tds["lean_py"], c=lean_py: c(td),
                "exported": lambda inputs=inputs, p=program: p(*inputs),
                "aoti": lambda inputs=inputs, p=package: p(*inputs),
            }
            times: dict[str, list[float]] = {k: [] for k in fns}
            with torch.no_grad(), set_exploration_type(mode):
                for fn in fns.values():
                    for _ in range(20):
                        fn()
                for _ in range(args.rounds):
                    for name, fn in fns.items():
                        times[name].append(time_it(fn, args.iters))
            m = {k: statistics.median(v) * 1e6 for k, v in times.items()}
            row = [mode_name, str(batch)] + [f"{m[k]:.0f}" for k in fns]
            row += [f"{m[k] / m['bare']:.2f}x" for k in ("eager", "compiled", "lean", "lean_py", "exported", "aoti")]
            row += [f"{m['eager'] / m['wrapped']:.2f}x", f"{m['eager_rng'] / m['wrapped']:.2f}x"]
            print("| " + " | ".join(row) + " |", flush=True)


def rollouts(args, policy, use_base_only, td3_actor) -> None:
    print("\n## Rollout (env.rollout frames/s on Hopper-v5, deterministic; ratio against the TD3 actor alone)")
    print(
        "| batch | TD3 actor | Multi-CALF eager | compiled | compile_policy | compile_policy, use_base only "
        "| eager/TD3 | compiled/TD3 | compile_policy/TD3 | use_base only/TD3 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for batch in (1, 8):
        torch._dynamo.reset()
        compiled = torch.compile(policy, fullgraph=True)
        lean = compile_policy(policy)
        one = compile_policy(use_base_only)
        env = make_gym_env("Hopper-v5", num_envs=batch, extra_transforms=[policy.make_tensordict_primer()], seed=0)
        fns = {"td3": td3_actor, "eager": policy, "compiled": compiled, "lean": lean, "one": one}
        rates: dict[str, list[float]] = {k: [] for k in fns}
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for fn in fns.values():
                env.rollout(50, fn, break_when_any_done=False)
            for _ in range(args.rounds):
                for name, fn in fns.items():
                    t0 = time.perf_counter()
                    env.rollout(args.rollout_steps, fn, break_when_any_done=False)
                    rates[name].append(args.rollout_steps * batch / (time.perf_counter() - t0))
        env.close()
        r = {k: statistics.median(v) for k, v in rates.items()}
        print(
            f"| {batch} | {r['td3']:.0f} | {r['eager']:.0f} | {r['compiled']:.0f} | {r['lean']:.0f} | {r['one']:.0f} | "
            f"{r['eager'] / r['td3']:.2f}x | {r['compiled'] / r['td3']:.2f}x | {r['lean'] / r['td3']:.2f}x | "
            f"{r['one'] / r['td3']:.2f}x |",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--iters", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--rollout-steps", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    # a cell's three compiled variants share MultiCALFModule.forward's entries, two each in a rollout
    # (compile_policy's docstring): a margin above Dynamo's default limit of 8
    torch._dynamo.config.recompile_limit = 32
    policy, default_coins, use_base_only, bare, wrapped, td3_actor = build()
    print(f"torch {torch.__version__}, threads={args.threads}, iters={args.iters}, rounds={args.rounds}")
    print(f"machine: {platform.processor() or platform.machine()}, {cpu_name()}")
    policy_steps(args, policy, default_coins, bare, wrapped)
    rollouts(args, policy, use_base_only, td3_actor)


if __name__ == "__main__":
    main()
