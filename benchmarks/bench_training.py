"""End-to-end training throughput: our TD3/PPO scripts vs TorchRL's sota scripts vs Stable-Baselines3.

Run ``python benchmarks/bench_training.py [--algo td3 ppo] [--threads 1] [--impl ours ours-workers ...]`` on
an otherwise idle machine (needs ``pip install -e ".[bench]"`` for SB3). Each implementation trains Hopper-v5 in a
subprocess for two frame budgets, back to back, with the same ``torch`` thread count; the steady
rate is ``(N2 - N1) / (t2 - t1)``, which cancels start-up and the fixed end-of-run work. The
script prints frames/s per implementation and the ratio of ours to each peer. A compiled variant runs once untimed
first, so inductor's on-disk caches are warm for both timed runs. ``--repeats R`` measures every implementation R
times in rounds (the order reversed every other round) and prints the median ratio with each round's: on a shared
machine the rate of one command moves 20-30% between calls, so one round's ratio is weak evidence. Our variants pin
every speed option, so a variant means the same whatever ``conf/`` defaults to:

* PPO ``ours``: the single-process layout (``env.normalizer=env collector.workers=1``, as the sota script), eager;
  ``ours-workers``: ``env.normalizer=policy collector.workers=2`` (two collector processes, two cores while
  collecting, one trainer), eager; ``ours-workers-compiled``: that with ``collector.compile_policy=true`` (each
  worker compiles its collection policy with ``compile_settings()``); ``ours-compiled``: that and
  ``optim.compile_update=true`` (the compiled gradient step, ``PPOUpdate``); all four with the standard env
  transforms (``env.bookkeeping=true``). ``ours-compiled-lean``: ``ours-compiled`` with ``env.bookkeeping=false`` (no
  per-step ``StepCounter``/``InitTracker``/``RewardSum``/``DoubleToFloat``; the same data): ``conf/ppo.yaml``'s
  defaults.
* TD3 ``ours``: eager updates (``optim.compile_update=false``); ``ours-compiled``: the
  compiled critic and actor steps (``TD3Update``, ``optim.compile_update=true``); ``ours-compiled-critic``: the
  critic step compiled, the actor step eager (``optim.compile_update=critic``); these three with the standard env
  transforms (``env.bookkeeping=true``). ``ours-lean`` and ``ours-compiled-critic-lean``: ``ours`` and
  ``ours-compiled-critic`` on the lean env (``env.bookkeeping=false``); ``ours-dynamo-lean``: both steps captured
  by Dynamo and run with eager kernels (``optim.compile_update=dynamo``, the eager updates bit for bit) on the lean
  env, ``conf/td3.yaml``'s defaults. All with fused Adam.

TorchRL's sota scripts ship in the torchrl wheel (``site-packages/sota-implementations``) without
their YAML configs; the configs below restate the published defaults (``pytorch/rl`` at
``ae9719f1``) with logging off and a short random warm-up.
"""

from __future__ import annotations

import argparse
import os
import site
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SOTA_TD3_CONFIG = """
env: {name: Hopper-v5, task: "", library: gymnasium, seed: 42, max_episode_steps: 1000}
collector: {total_frames: 1000000, init_random_frames: 1000, init_env_steps: 1000, frames_per_batch: 1000,
            reset_at_each_iter: false, device: null, env_per_collector: 8, num_workers: 1}
replay_buffer: {prb: 0, size: 1000000, scratch_dir: null}
optim: {utd_ratio: 1.0, gamma: 0.99, loss_function: l2, lr: 3.0e-4, weight_decay: 0.0, adam_eps: 1e-4,
        batch_size: 256, target_update_polyak: 0.995, policy_update_delay: 2, policy_noise: 0.2, noise_clip: 0.5}
network: {hidden_sizes: [256, 256], activation: relu, device: null}
logger: {backend: "", project_name: x, group_name: null, exp_name: x, mode: offline, eval_iter: 100000000, video: false}
compile: {compile: false, compile_mode: null, cudagraphs: false}
"""
SOTA_PPO_CONFIG = """
env: {env_name: Hopper-v5, backend: gym, config_overrides: {}, num_envs: 1, batch_mode: parallel,
      normalize_observation: true, max_episode_steps: null}
collector: {frames_per_batch: 2048, total_frames: 1000000}
logger: {backend: "", project_name: x, group_name: null, exp_name: x, test_interval: 100000000,
         num_test_episodes: 1, video: false}
optim: {lr: 3e-4, weight_decay: 0.0, anneal_lr: true, device: null}
loss: {gamma: 0.99, mini_batch_size: 64, ppo_epochs: 10, gae_lambda: 0.95, clip_epsilon: 0.2,
       anneal_clip_epsilon: false, critic_coeff: 0.25, entropy_coeff: 0.0, loss_critic_type: l2}
compile: {compile: false, compile_mode: null, cudagraphs: false}
checkpoint: {path: null, interval: 0}
"""
SB3 = """
import sys, torch
torch.set_num_threads({threads})
import gymnasium as gym
from stable_baselines3 import PPO, TD3
env = gym.make("Hopper-v5")
if "{algo}" == "td3":
    model = TD3("MlpPolicy", env, learning_starts=1000, batch_size=256, policy_kwargs=dict(net_arch=[256, 256]),
                seed=0, device="cpu")
else:
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
model.learn(total_timesteps={frames})
"""


def sota_dir() -> Path:
    for sp in site.getsitepackages():
        path = Path(sp) / "sota-implementations"
        if path.is_dir():
            return path
    raise FileNotFoundError("sota-implementations not found in site-packages (it ships with the torchrl wheel).")


#: our variants: the overrides each pins (``SPEED[algo][impl]``)
SPEED = {
    "ppo": {
        "ours": [
            *("env.normalizer=env", "collector.workers=1"),
            *("collector.compile_policy=false", "optim.compile_update=false", "env.bookkeeping=true"),
        ],
        "ours-workers": [
            *("env.normalizer=policy", "collector.workers=2"),
            *("collector.compile_policy=false", "optim.compile_update=false", "env.bookkeeping=true"),
        ],
        "ours-workers-compiled": [
            *("env.normalizer=policy", "collector.workers=2"),
            *("collector.compile_policy=true", "optim.compile_update=false", "env.bookkeeping=true"),
        ],
        "ours-compiled": [
            *("env.normalizer=policy", "collector.workers=2"),
            *("collector.compile_policy=true", "optim.compile_update=true", "env.bookkeeping=true"),
        ],
        "ours-compiled-lean": [
            *("env.normalizer=policy", "collector.workers=2"),
            *("collector.compile_policy=true", "optim.compile_update=true", "env.bookkeeping=false"),
        ],
    },
    "td3": {
        "ours": ["optim.compile_update=false", "env.bookkeeping=true"],
        "ours-compiled": ["optim.compile_update=true", "env.bookkeeping=true"],
        "ours-compiled-critic": ["optim.compile_update=critic", "env.bookkeeping=true"],
        "ours-lean": ["optim.compile_update=false", "env.bookkeeping=false"],
        "ours-compiled-critic-lean": ["optim.compile_update=critic", "env.bookkeeping=false"],
        "ours-dynamo-lean": ["optim.compile_update=dynamo", "env.bookkeeping=false"],
    },
}


def command(impl: str, algo: str, frames: int, threads: int, tmp: Path) -> list[str]:
    if impl.startswith("ours"):
        if impl not in SPEED[algo]:
            raise ValueError(f"--impl {impl} is not a {algo} variant; {algo} has {sorted(SPEED[algo])}.")
        common = [
            f"collector.total_frames={frames}",
            "logger.backend=",
            "logger.progress_bar=false",
            "logger.eval_interval=100000000",
            "checkpoint.interval=0",
            f"optim.num_threads={threads}",
            f"hydra.run.dir={tmp}/{impl}_{algo}_{frames}",
        ]
        common += SPEED[algo][impl]
        if algo == "td3":
            common += ["collector.init_random_frames=1000", "checkpoint.save_buffer=false", "optim.buffer_size=100000"]
        return [sys.executable, str(ROOT / "scripts" / f"train_{algo}.py"), *common]
    if impl == "sota":
        cfg_dir = tmp / f"sota_{algo}_cfg"
        cfg_dir.mkdir(exist_ok=True)
        (cfg_dir / "config.yaml").write_text(SOTA_TD3_CONFIG if algo == "td3" else SOTA_PPO_CONFIG)
        script = sota_dir() / ("td3/td3.py" if algo == "td3" else "ppo/ppo_mujoco.py")
        return [
            sys.executable,
            str(script),
            "--config-dir",
            str(cfg_dir),
            "--config-name",
            "config",
            f"collector.total_frames={frames}",
            f"hydra.run.dir={tmp}/sota_{algo}_{frames}",
        ]
    return [sys.executable, "-c", SB3.format(threads=threads, algo=algo, frames=frames)]


def timed(cmd: list[str], threads: int) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "RL_WARNINGS": "0"}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:3])} failed:\n{proc.stderr[-3000:]}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--algo", nargs="+", default=["td3", "ppo"], choices=["td3", "ppo"])
    impls = [
        *(
            "ours",
            "ours-workers",
            "ours-workers-compiled",
            "ours-compiled",
            "ours-compiled-lean",
            "ours-lean",
            "ours-compiled-critic",
            "ours-compiled-critic-lean",
            "ours-dynamo-lean",
        ),
        *("sota", "sb3"),
    ]
    parser.add_argument("--impl", nargs="+", default=["ours", "sota", "sb3"], choices=impls)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--td3-frames", type=int, nargs=2, default=[2000, 5000])
    parser.add_argument("--ppo-frames", type=int, nargs=2, default=[4096, 16384])
    parser.add_argument(
        "--repeats", type=int, default=1, help="rounds over the implementations (order reversed every other round)"
    )
    args = parser.parse_args()
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1; got {args.repeats}.")
    for name, frames, batch in (("--td3-frames", args.td3_frames, 1000), ("--ppo-frames", args.ppo_frames, 2048)):
        if any(n % batch for n in frames):
            # TorchRL collectors round total_frames up to a whole batch; SB3 does not: keep the budgets comparable
            raise ValueError(f"{name} must be multiples of the collector batch ({batch}); got {frames}.")
    import torch

    print(f"torch {torch.__version__}, threads={args.threads}, cpu count={os.cpu_count()}")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for algo in args.algo:
            n1, n2 = args.td3_frames if algo == "td3" else args.ppo_frames
            impls = [i for i in args.impl if not (i.startswith("ours") and i not in SPEED[algo])]
            for impl in impls:
                if "compiled" in impl:
                    # an untimed run first fills inductor's on-disk caches, so every timed run finds them warm (a cold
                    # compile in the first one only would inflate the difference)
                    timed(command(impl, algo, n1, args.threads, tmp), args.threads)
            rounds: list[dict[str, float]] = []
            for r in range(args.repeats):
                rates = {}
                for impl in impls if r % 2 == 0 else impls[::-1]:
                    t1 = timed(command(impl, algo, n1, args.threads, tmp), args.threads)
                    t2 = timed(command(impl, algo, n2, args.threads, tmp), args.threads)
                    rates[impl] = (n2 - n1) / (t2 - t1)
                    print(
                        f"{algo} {impl:>21}: {rates[impl]:8.1f} frames/s  (N={n1}: {t1:.1f}s, N={n2}: {t2:.1f}s)"
                        + (f"  [round {r + 1}]" if args.repeats > 1 else ""),
                        flush=True,
                    )
                rounds.append(rates)
            for mine in [impl for impl in impls if impl.startswith("ours")]:
                for impl in impls:
                    if impl != mine and (
                        not impl.startswith("ours")
                        or impl in ("ours", "ours-compiled", "ours-compiled-critic", "ours-lean")
                    ):
                        ratios = [rates[mine] / rates[impl] for rates in rounds]
                        per_round = f"  (rounds: {', '.join(f'{x:.2f}x' for x in ratios)})" if len(ratios) > 1 else ""
                        print(f"{algo} {mine} / {impl}: {statistics.median(ratios):.2f}x{per_round}")


if __name__ == "__main__":
    main()
