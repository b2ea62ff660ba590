"""More than two policies and other comparators (pre-registered in docs/results/k_policies.md).

Hopper-v5, on the checkpoint ladder: the alternative is the PPO ladder file with the highest manifest mean, the
base candidates the TD3 files ranked by manifest mean (K = 1, 2, 3: the top K), each comparator (``relative``,
``paper``, ``same_critic``), 30 episodes on fresh initial states (env seed 2). Every single policy runs once on the
same states; each Multi-CALF run is compared, paired by episode, with the best single policy and with the
two-policy (K = 1) Multi-CALF of the same comparator.

The linear system (LQR alternative, bases steering to wrong points, ``studies/guarantees/verify.py``'s stress case)
and Pendulum-v1 (energy controller; bases the shipped TD3 and the stress-case controller): goal-reaching rates with
Clopper-Pearson intervals for each comparator that the bases' critics allow and each K. The policies, envs and
summaries are those of the guarantee checks (:mod:`studies.guarantees.checks`).

Run from the repository root: ``python -m studies.k_policies.run --out docs/results/k_policies`` (``--only hopper``,
``linear`` or ``pendulum`` runs one part; ``--render-only`` runs nothing and writes the tables again from the JSON
files in ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import ExplorationType, set_exploration_type

from studies.guarantees.checks import CONFIG as GUARANTEES_CONFIG
from studies.guarantees.checks import (
    goal_summary,
    linear_components,
    linear_rollout,
    pendulum_bases,
    pendulum_rollout,
)
from studies.k_policies.page import goal_rates_markdown, hopper_markdown
from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents import load_agent, load_td3, load_value
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.evaluation.episodes import first_episode_falls, first_episode_mask, first_episode_stats

REPO_ROOT = Path(__file__).resolve().parents[2]
LADDER = REPO_ROOT / "checkpoints" / "hopper-v5" / "ladder"
#: The pre-registered setting (docs/results/k_policies.md).
RELAX = GeometricRelax(p_relax=0.8, decay=0.99)
NU, COIN_SEED = 0.01, 0
HOPPER_EPISODES, HOPPER_SEED = 30, 2
COMPARATORS = ("relative", "paper", "same_critic")
KS = (1, 2, 3)


#: Fixed at registration (2026-12-15) from the manifest then: the best PPO file, and the TD3 files ranked by mean.
ALT_FILE = "ppo_s1_01001472.pt"
BASE_FILES = ("td3_s1_00475000.pt", "td3_s1_00450000.pt", "td3_s1_00425000.pt")


def hopper_rollout(policy, primer=None) -> dict[str, list]:
    env = make_gym_env(
        "Hopper-v5",
        num_envs=HOPPER_EPISODES,
        batch_mode="vector",
        max_episode_steps=1000,
        seed=HOPPER_SEED,
        extra_transforms=[primer] if primer is not None else [],
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        ro = env.rollout(1000, policy, break_when_any_done=False)
    env.close()
    returns, _, _ = first_episode_stats(ro)
    out = {"returns": returns.tolist(), "falls": first_episode_falls(ro).tolist()}
    if primer is not None:
        alive = first_episode_mask(ro["next", "done"]).squeeze(-1)
        choice = ro["multicalf", "choice"].squeeze(-1)
        out["base_count"] = ((choice < policy.num_bases) & alive).sum(-1).tolist()
        out["choice_share"] = [float(((choice == k) & alive).sum() / alive.sum()) for k in range(policy.num_bases + 1)]
    return out


def hopper_header() -> str:
    """The line above the Hopper tables: the files, the episodes and the setting."""
    return (
        f"Alternative: `{Path(ALT_FILE).stem}`; candidates in order: "
        + ", ".join(f"`{Path(f).stem}`" for f in BASE_FILES)
        + f". {HOPPER_EPISODES} episodes, env seed {HOPPER_SEED}, lambda 0.99, p_relax 0.8, nu 0.01, coin seed 0."
    )


def render(out: Path, part: str) -> str:
    """``--render-only``: one part's table written again from its saved JSON (``hopper.json``: every episode's
    return; ``linear.json`` / ``pendulum.json``: the goal counts), no rollout; Hopper's verdicts by the current rule
    (:func:`~torchrl_multicalf.evaluation.paired_comparison.paired_difference`)."""
    saved = json.loads((out / f"{part}.json").read_text())
    if part != "hopper":
        md = goal_rates_markdown(saved)
    else:
        keys = ("returns", "falls", "base_count", "choice_share")
        runs = {(r["comparator"], r["K"]): {k: r[k] for k in keys} for r in saved["runs"]}
        md, best, _ = hopper_markdown(saved["singles"], runs, header=hopper_header(), budget=RELAX.total())
        if best != saved["best"]:
            raise ValueError(f"{out / 'hopper.json'}: the best single policy is {best}, saved as {saved['best']}.")
    atomic_write((out / f"{part}.md"), md)
    return md


def hopper(out: Path) -> str:
    alt_row = {"file": ALT_FILE}
    base_rows = [{"file": f} for f in BASE_FILES]
    alt = load_agent(LADDER / alt_row["file"], env_id="Hopper-v5")
    bases = [load_td3(LADDER / r["file"], env_id="Hopper-v5") for r in base_rows]
    singles = {Path(alt_row["file"]).stem: hopper_rollout(alt[0])}
    for row, base in zip(base_rows, bases, strict=True):
        singles[Path(row["file"]).stem] = hopper_rollout(base[0])
        print(f"{row['file']}: {torch.tensor(singles[Path(row['file']).stem]['returns']).mean():.1f}", flush=True)
    runs = {}
    for comparator in COMPARATORS:
        for k in KS:
            policy = MultiCALFModule.from_policies(
                bases[:k], alt, relax=RELAX, nu=NU, comparator=comparator, seed=COIN_SEED
            )
            runs[(comparator, k)] = hopper_rollout(policy, policy.make_tensordict_primer())
            print(f"{comparator} K={k}: {torch.tensor(runs[(comparator, k)]['returns']).mean():.1f}", flush=True)
    md, best, table = hopper_markdown(singles, runs, header=hopper_header(), budget=RELAX.total())
    atomic_write((out / "hopper.md"), md)
    atomic_write((out / "hopper.json"), json.dumps({"singles": singles, "runs": table, "best": best}, indent=2))
    return md


def goal_rates(out: Path, task: str) -> str:
    cfg = OmegaConf.load(GUARANTEES_CONFIG)
    assert isinstance(cfg, DictConfig)
    cfg.env.num_envs, cfg.pendulum.num_envs = 400, 256
    rows = []
    if task == "linear":
        lqr, _, alt, _ = linear_components(cfg)
        targets = ([1.0, 0.0], [0.0, 1.0], [-1.0, 0.0])
        candidates = [(lqr.controller(target=c), lqr.value(center=c)) for c in targets]
        comparators, ks = ("relative", "paper"), tuple(KS)

        def rollout(policy, primer=None):
            return linear_rollout(cfg, policy, primer)
    else:
        alt = (EnergySwingUpController(), load_value(REPO_ROOT / cfg.pendulum.value))
        candidates = list(pendulum_bases(cfg, REPO_ROOT).values())  # [TD3, the stress-case controller]
        comparators, ks = ("relative", "paper"), (1, 2)
        goal = BoxGoalDistance(list(cfg.pendulum.goal_center), list(cfg.pendulum.goal_half_widths))

        def rollout(policy, primer=None):
            return pendulum_rollout(cfg, policy, goal, primer)

    def summary(name, ro, relax=None):
        return goal_summary(name, ro, cfg, relax)[0]

    rows.append(summary("alternative alone", rollout(alt[0])))
    for comparator in comparators:
        for k in ks:
            policy = MultiCALFModule.from_policies(
                candidates[:k],
                alt,
                relax=RELAX,
                nu=NU,
                comparator=comparator,
                generator=torch.Generator().manual_seed(COIN_SEED),
            )
            s = summary(f"Multi-CALF, {comparator}, K={k}", rollout(policy, policy.make_tensordict_primer()), RELAX)
            rows.append(s)
            print(f"{task} {comparator} K={k}: {s['reached_G']}/{s['episodes']}", flush=True)
    md = goal_rates_markdown(rows)
    atomic_write((out / f"{task}.md"), md)
    keep = [{k: v for k, v in r.items() if not isinstance(v, list)} for r in rows]
    atomic_write((out / f"{task}.json"), json.dumps(keep, indent=2))
    return md


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "outputs" / "k_policies")
    parser.add_argument("--only", choices=["hopper", "linear", "pendulum"], default=None)
    parser.add_argument(
        "--render-only", action="store_true", help="run nothing: write the tables again from the saved JSON in --out"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    for part in ("hopper", "linear", "pendulum"):
        if args.only in (None, part):
            if args.render_only:
                print(render(args.out, part), flush=True)
            else:
                print(hopper(args.out) if part == "hopper" else goal_rates(args.out, part), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
