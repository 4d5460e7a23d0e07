#!/usr/bin/env bash
# Ship one fold's trained baselines and evaluate them: scripts/evaluate_baselines.sh FOLD...
# Copies runs/{lstm,social-lstm}/FOLD.pt into model/checkpoints/ and writes
# results/{sgan,paper}_baselines-FOLD.json, which scripts/write_results.py merges with the
# Social Attention results of the same command (scripts/evaluate_fold.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
for fold in "$@"; do
  for arch in lstm social-lstm; do
    mkdir -p "model/checkpoints/$arch"
    cp "runs/$arch/${fold}.pt" "model/checkpoints/$arch/${fold}.pt"
  done
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --arch lstm social-lstm --protocol "$protocol" --samples 20 \
      --bf16 --json "results/${protocol}_baselines-${fold}.json"
  done
done
