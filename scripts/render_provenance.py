"""A provenance video of one Multi-CALF episode on Hopper-v5: every frame marked by the policy that acted.

Usage (headless MuJoCo needs ``MUJOCO_GL=egl``)::

    MUJOCO_GL=egl python scripts/render_provenance.py --base checkpoints/hopper-v5/td3.pt \\
        --alt checkpoints/hopper-v5/ppo.pt --out docs/results/videos/shipped_pair.gif

Either checkpoint may be TD3 or PPO (``load_agent``), in either role.

Each frame carries a coloured bar (orange: the base acted, blue: the alternative), ``rho_t`` and the running base
count against ``relax.total()``. The episode is deterministic (actors' modes), coins from ``--coin-seed``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.envs.utils import step_mdp

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents import load_agent
from torchrl_multicalf.envs import make_gym_env

ROOT = Path(__file__).resolve().parents[1]
BASE, ALT = (230, 120, 20), (40, 90, 200)


def annotate(frame: np.ndarray, t: int, use_base: bool, rho: float, count: int, total: float) -> Image.Image:
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    w = img.width
    draw.rectangle([0, 0, w, 22], fill=BASE if use_base else ALT)
    who = "base (TD3)" if use_base else "alternative (PPO)"
    draw.text((4, 5), f"t={t:4d}  {who}", fill=(255, 255, 255))
    draw.rectangle([0, img.height - 18, w, img.height], fill=(255, 255, 255))
    draw.text((4, img.height - 15), f"rho_t={rho:.3f}  base actions {count}/{total:.0f}", fill=(0, 0, 0))
    return img


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", type=Path, default=ROOT / "checkpoints/hopper-v5/td3.pt")
    parser.add_argument("--alt", type=Path, default=ROOT / "checkpoints/hopper-v5/ppo.pt")
    parser.add_argument("--out", type=Path, default=ROOT / "docs/results/videos/shipped_pair.gif")
    parser.add_argument("--env-seed", type=int, default=0)
    parser.add_argument("--coin-seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--every", type=int, default=4, help="keep one frame in this many")
    parser.add_argument("--size", type=int, default=200)
    args = parser.parse_args()
    relax = GeometricRelax(p_relax=0.8, decay=0.99)
    policy = MultiCALFModule(
        *load_agent(args.base, env_id="Hopper-v5"),
        *load_agent(args.alt, env_id="Hopper-v5"),
        relax=relax,
        seed=args.coin_seed,
    )
    env = make_gym_env(
        "Hopper-v5",
        seed=args.env_seed,
        max_episode_steps=args.steps,
        extra_transforms=[policy.make_tensordict_primer()],
        gym_kwargs={
            "render_mode": "rgb_array",
            "width": args.size,
            "height": args.size,
            "camera_name": "track",  # the model's camera that follows the hopper's centre of mass
        },
    )
    frames, count = [], 0
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for t in range(args.steps):
            td = env.step(policy(td))
            use = bool(td["multicalf", "use_base"])
            count += int(use)
            if t % args.every == 0 or use:
                frame = env.base_env.render()
                frames.append(annotate(frame, t, use, float(td["multicalf", "rho"]), count, relax.total()))
            if bool(td["next", "done"]):
                break
            td = step_mdp(td)
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(args.out, save_all=True, append_images=frames[1:], duration=60, loop=0, optimize=True)
    print(f"{args.out}: {len(frames)} frames, episode of {t + 1} steps, {count} base actions")


if __name__ == "__main__":
    main()
