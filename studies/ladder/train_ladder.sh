#!/usr/bin/env bash
# Trains the Hopper-v5 checkpoint ladder (issue: "Does the combination pay?"), one run at a time on one core:
# TD3 seeds 1 and 2 to 600k frames with a weights-only snapshot every 25k frames from 300k, and PPO seeds 1 and 2
# to 1M frames with a snapshot every 100k frames. Each run resumes from its own checkpoint when re-launched, so
# the script can be stopped and started again. Usage (from the repository root):
#   nohup bash studies/ladder/train_ladder.sh outputs/ladder [td3:1 ppo:1 ppo:2 td3:2] > outputs/ladder.log 2>&1 &
# The optional list names the runs (algo:seed) in order; by default all four.
# Then ship the snapshots: python -m studies.ladder.build_ladder outputs/ladder/td3_s1 outputs/ladder/ppo_s1 ...
set -uo pipefail
root="${1:-outputs/ladder}"
shift || true
runs=("$@")
if [ ${#runs[@]} -eq 0 ]; then runs=(td3:1 ppo:1 ppo:2 td3:2); fi
mkdir -p "$root"
run() {  # algo seed extra-overrides...
  local algo="$1" seed="$2"; shift 2
  local dir="$root/${algo}_s${seed}" resume=()
  if [ -f "$dir/done" ]; then echo "[ladder] $algo seed $seed already done"; return 0; fi
  if [ -f "$dir/$algo.pt" ]; then resume=("checkpoint.resume=$dir/$algo.pt"); fi
  echo "[ladder] $(date -u +%FT%TZ) start $algo seed $seed ${resume[*]:-fresh}"
  if python "scripts/train_$algo.py" "env.seed=$seed" "hydra.run.dir=$dir" logger.progress_bar=false \
      "${resume[@]}" "$@"; then
    touch "$dir/done"; echo "[ladder] $(date -u +%FT%TZ) done $algo seed $seed"
  else
    echo "[ladder] $(date -u +%FT%TZ) FAILED $algo seed $seed (rc $?)"
  fi
}
# the settings the ladder was trained with (before fused Adam, the compiled steps and the lean env became defaults); PPO's GAE has
# been TorchRL's vectorised estimate since 4aa19fd (the same advantages to float rounding, so not bit-for-bit the runs)
td3=(collector.total_frames=600_000 checkpoint.snapshot_interval=25_000 checkpoint.snapshot_start=300_000
     optim.compile_update=false optim.fused=false env.bookkeeping=true)  # as trained (eager, torch's default Adam)
ppo=(collector.total_frames=1_000_000 checkpoint.snapshot_interval=100_000 env.normalizer=env collector.workers=1
     collector.compile_policy=false optim.compile_update=false optim.fused=false env.bookkeeping=true)  # as trained (one process, eager)
for spec in "${runs[@]}"; do
  algo="${spec%%:*}" seed="${spec##*:}"
  case "$algo" in
    td3) run td3 "$seed" "${td3[@]}" ;;
    ppo) run ppo "$seed" "${ppo[@]}" ;;
    *) echo "[ladder] unknown run $spec (expected td3:<seed> or ppo:<seed>)"; exit 2 ;;
  esac
done
