"""Run the critics-or-rule study (pre-registered: docs/results/critics_or_rule.md) and write its tables.

Each (pair, arm) result is kept as JSON under ``--out`` and not run again; ``--arms`` picks arms by name (a
substring), ``--pairs`` pairs by index (0-5). ``--table`` only writes ``summary.md`` from what is there.

    python -m studies.critics_or_rule.run --out docs/results/critics_or_rule --arms TD3 PPO Multi-CALF budget commit

``--confirm`` runs the given arms on the registered confirmation episodes (100, env seed 4) into ``OUT/confirm``.
``--diagnosis`` adds the critic diagnosis of each pair (``diagnosis.json``, table ``diagnosis.md``). Several
processes may run the same command: each job is claimed by an exclusive ``.running`` file (left behind if a process
is killed: delete it to run that job again). ``--table`` runs nothing: the tables come from the saved episodes, their
verdicts by the current rule (:func:`studies.critics_or_rule.arms.compare`), so it re-renders the shipped pages:

    python -m studies.critics_or_rule.run --table && python -m studies.critics_or_rule.run --table --confirm
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from studies.critics_or_rule.arms import (
    ARMS,
    CONFIRM_EPISODES,
    CONFIRM_SEED,
    PAIRS,
    arm_result,
    compare,
    run_arm,
    run_diagnosis,
)
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.stats import format_p

REPO_ROOT = Path(__file__).resolve().parents[2]


def pair_dir(out: Path, td3: str, ppo: str) -> Path:
    return out / f"{td3}__{ppo}"


def result_path(out: Path, td3: str, ppo: str, arm: str) -> Path:
    return pair_dir(out, td3, ppo) / (
        arm.replace(" ", "_").replace("=", "").replace("(", "").replace(")", "") + ".json"
    )


def fmt_ci(ci) -> str:
    return f"[{ci[0]:+.0f}, {ci[1]:+.0f}]"


def table(out: Path) -> str:
    lines = [
        "| pair | arm | mean return [95% CI] | falls | base actions / budget | minus the better component [95% CI] "
        "| p | verdict | cost (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for group, td3, ppo in PAIRS:
        found = {arm.name: result_path(out, td3, ppo, arm.name) for arm in ARMS}
        results = {name: json.loads(p.read_text()) for name, p in found.items() if p.exists()}
        if "TD3" not in results or "PPO" not in results:
            continue
        better_name = max(("TD3", "PPO"), key=lambda n: sum(results[n]["returns"]))
        better = results[better_name]["returns"]
        oracle = [max(a, b) for a, b in zip(results["TD3"]["returns"], results["PPO"]["returns"], strict=True)]
        label = f"{td3}, {ppo} ({group})"
        rows = [
            ("TD3", results["TD3"]),
            ("PPO", results["PPO"]),
            ("oracle (per episode)", {"returns": oracle, "falls": [0] * len(oracle)}),
        ]
        rows += [(arm.name, results[arm.name]) for arm in ARMS[2:] if arm.name in results]
        for name, res in rows:
            r = arm_result(res)
            falls = "-" if name.startswith("oracle") else f"{100 * r['falls']:.0f}%"
            budget = "-"
            if "base_actions" in r:
                budget = f"{r['base_actions']:.1f} / " + ("-" if r["budget"] is None else f"{r['budget']:.0f}")
            if name in ("TD3", "PPO"):
                cmp = ("better" if name == better_name else "-", "-", "-")
            else:
                c = compare(res["returns"], better)
                cmp = (f"{c['gain']:+.1f} {fmt_ci(c['ci'])}", format_p(c["p"]), c["verdict"])
            cost = f"{res['seconds']:.0f}" if "seconds" in res else "-"
            lines.append(
                f"| {label} | {name} | {r['mean']:.0f} {fmt_ci(r['ci']).replace('+', '')} | {falls} | {budget} | "
                f"{cmp[0]} | {cmp[1]} | {cmp[2]} | {cost} |"
            )
            label = ""
    return "\n".join(lines) + "\n"


def diagnosis_table(out: Path) -> str:
    lines = [
        "| pair | steps | agreement | learned prefers base | simulated prefers base | corr. TD3 Q | corr. PPO V "
        "| cost (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for group, td3, ppo in PAIRS:
        path = pair_dir(out, td3, ppo) / "diagnosis.json"
        if not path.exists():
            lines.append(f"| {td3}, {ppo} ({group}) | not run | | | | | | |")
            continue
        d = json.loads(path.read_text())
        lines.append(
            f"| {td3}, {ppo} ({group}) | {d['steps']} | {100 * d['agreement']:.1f}% | "
            f"{100 * d['learned_prefers_base']:.1f}% | {100 * d['simulated_prefers_base']:.1f}% | "
            f"{d['corr_base']:+.2f} | {d['corr_alt']:+.2f} | {d['seconds']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def claim(path: Path) -> bool:
    """True if this process may run the job whose result is ``path`` (not done, not claimed by another)."""
    if path.exists():
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.close(os.open(path.with_suffix(".running"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def save(path: Path, result: dict) -> None:
    atomic_write(path, json.dumps(result))
    path.with_suffix(".running").unlink()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "results" / "critics_or_rule")
    parser.add_argument("--arms", nargs="*", default=None, help="arm names (substrings); default: every arm")
    parser.add_argument("--pairs", nargs="*", type=int, default=None, help="pair indices 0-5; default: all")
    parser.add_argument("--table", action="store_true", help="only write summary.md")
    parser.add_argument("--diagnosis", action="store_true", help="also run the critic diagnosis of each pair")
    parser.add_argument(
        "--confirm",
        action="store_true",
        help=f"the registered confirmation: {CONFIRM_EPISODES} episodes, env seed {CONFIRM_SEED}, into OUT/confirm",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    run_kwargs: dict[str, int] = {"num_envs": CONFIRM_EPISODES, "seed": CONFIRM_SEED} if args.confirm else {}
    if args.confirm:
        args.out = args.out / "confirm"
    if not args.table:
        arms = [a for a in ARMS if args.arms is None or any(s in a.name for s in args.arms)]
        pairs = [PAIRS[i] for i in (args.pairs if args.pairs is not None else range(len(PAIRS)))]
        print(f"critics_or_rule: {len(arms)} arms x {len(pairs)} pairs -> {args.out}", flush=True)
        for group, td3, ppo in pairs:
            for arm in arms:
                path = result_path(args.out, td3, ppo, arm.name)
                if not claim(path):
                    continue
                start = time.perf_counter()
                result = run_arm(arm, td3, ppo, root=REPO_ROOT, **run_kwargs)  # type: ignore[arg-type]
                result["seconds"] = time.perf_counter() - start
                save(path, result)
                mean = sum(result["returns"]) / len(result["returns"])
                print(f"  {td3} / {ppo} ({group}): {arm.name}: {mean:.1f} in {result['seconds']:.0f} s", flush=True)
            path = pair_dir(args.out, td3, ppo) / "diagnosis.json"
            if args.diagnosis and claim(path):
                start = time.perf_counter()
                result = run_diagnosis(td3, ppo, root=REPO_ROOT, **run_kwargs)
                result["seconds"] = time.perf_counter() - start
                save(path, result)
                print(
                    f"  {td3} / {ppo} ({group}): diagnosis: agreement {result['agreement']:.3f} "
                    f"in {result['seconds']:.0f} s",
                    flush=True,
                )
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write((args.out / "summary.md"), table(args.out))
    if args.confirm:  # the registration confirms arms; the diagnosis is of the 30-episode runs
        print(f"wrote {args.out / 'summary.md'}")
        return
    atomic_write((args.out / "diagnosis.md"), diagnosis_table(args.out))
    print(f"wrote {args.out / 'summary.md'} and diagnosis.md")


if __name__ == "__main__":
    main()
