"""Evaluates training snapshots and ships them as the checkpoint ladder (``checkpoints/hopper-v5/ladder/``).

Usage (from the repository root)::

    python -m studies.ladder.build_ladder outputs/ladder/td3_s1 outputs/ladder/ppo_s1 [...]

For every ``snapshots/*.pt`` of the given run folders (written by ``checkpoint.snapshot_interval``),
not yet in the manifest: evaluates the actor deterministically on the same 30 initial states
(one batched Hopper-v5 env, seed ``--seed``), copies the file to the ladder folder as
``{algo}_s{seed}_{frames:08d}.pt`` (weights only: snapshots carry no ``train_state``), and appends
a row to ``manifest.csv`` (``file,algo,seed,frames,eval_return_mean,eval_return_std,eval_episodes``).
``SHA256SUMS`` is rewritten over every ladder file. Re-running it adds only new snapshots.
"""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf.agents.checkpoint import read_checkpoint, sha256_of
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.evaluation.episodes import first_episode_stats

ROOT = Path(__file__).resolve().parents[2]
COLUMNS = ["file", "algo", "seed", "frames", "eval_return_mean", "eval_return_std", "eval_episodes"]


@torch.no_grad()
def evaluate(actor, *, episodes: int, seed: int, max_steps: int = 1000) -> torch.Tensor:
    """Deterministic returns of ``episodes`` episodes from the same initial states (``seed``)."""
    env = make_gym_env("Hopper-v5", num_envs=episodes, batch_mode="vector", max_episode_steps=max_steps, seed=seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, actor, break_when_any_done=False)
    env.close()
    returns, _, finished = first_episode_stats(rollout)
    assert bool(finished.all()), "every first episode must end within max_steps"
    return returns.reshape(-1)


def read_manifest(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def write_sums(ladder: Path) -> None:
    files = sorted(p for p in ladder.glob("*.pt"))
    atomic_write((ladder / "SHA256SUMS"), "".join(f"{sha256_of(p)}  {p.name}\n" for p in files))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="training run folders holding snapshots/")
    parser.add_argument("--ladder", type=Path, default=ROOT / "checkpoints/hopper-v5/ladder")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=20_261_214, help="seed of the evaluation env")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    args.ladder.mkdir(parents=True, exist_ok=True)
    manifest_path = args.ladder / "manifest.csv"
    rows = read_manifest(manifest_path)
    known = {r["file"] for r in rows}
    for run in args.runs:
        for snap in sorted((run / "snapshots").glob("*.pt")):
            payload = read_checkpoint(snap)
            algo, frames = payload["algo"], int(payload["frames"])
            train_seed = int(payload["config"]["env"]["seed"])
            name = f"{algo}_s{train_seed}_{frames:08d}.pt"
            if name in known:
                continue
            actor = (load_td3 if algo == "td3" else load_ppo)(snap, env_id="Hopper-v5")[0]
            returns = evaluate(actor, episodes=args.episodes, seed=args.seed)
            shutil.copyfile(snap, args.ladder / name)
            row = {
                "file": name,
                "algo": algo,
                "seed": train_seed,
                "frames": frames,
                "eval_return_mean": f"{returns.mean().item():.2f}",
                "eval_return_std": f"{returns.std().item():.2f}",
                "eval_episodes": returns.numel(),
            }
            rows.append(row)
            known.add(name)
            print(",".join(str(row[c]) for c in COLUMNS), flush=True)
            rows.sort(key=lambda r: (r["algo"], int(r["seed"]), int(r["frames"])))
            with open(manifest_path, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=COLUMNS)
                writer.writeheader()
                writer.writerows(rows)
            write_sums(args.ladder)


if __name__ == "__main__":
    main()
