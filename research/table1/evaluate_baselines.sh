#!/usr/bin/env bash
# Ship one fold's trained rollout-head baselines and evaluate them: research/table1/evaluate_baselines.sh FOLD...
# Copies runs/{lstm,social-lstm}/FOLD.pt into model/checkpoints/rollout/ and writes
# research/table1/{sgan,paper}_baselines-FOLD.json, which scripts/write_results.py merges with the
# Social Attention results of the same command (research/training/evaluate_fold.sh).
set -euo pipefail
cd "$(dirname "$0")/../.."
for fold in "$@"; do
  for arch in lstm social-lstm; do
    mkdir -p "model/checkpoints/rollout/$arch"
    cp "runs/$arch/${fold}.pt" "model/checkpoints/rollout/$arch/${fold}.pt"
  done
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --arch lstm social-lstm --head rollout --protocol "$protocol" --samples 20 \
      --bf16 --json "research/table1/${protocol}_baselines-${fold}.json"
  done
done
