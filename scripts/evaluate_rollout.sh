#!/usr/bin/env bash
# Social Attention with the paper's rollout head, scored beside the modes head (fp32, with the
# NLL and calibration keys): scripts/evaluate_rollout.sh FOLD...
# Writes results/rollout_{sgan,paper}-FOLD.json, which scripts/write_results.py merges.
set -euo pipefail
cd "$(dirname "$0")/.."
for fold in "$@"; do
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --head rollout --protocol "$protocol" --samples 20 \
      --json "results/rollout_${protocol}-${fold}.json"
  done
done
