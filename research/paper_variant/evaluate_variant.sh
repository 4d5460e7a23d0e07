#!/usr/bin/env bash
# Ship one fold's paper-variant Social Attention and evaluate it: research/paper_variant/evaluate_variant.sh FOLD...
# Copies runs/FOLD-paper.pt to model/checkpoints/rollout/ and writes research/paper_variant/variant_{sgan,paper}-FOLD.json.
set -euo pipefail
cd "$(dirname "$0")/../.."
for fold in "$@"; do
  cp "runs/${fold}-paper.pt" "model/checkpoints/rollout/${fold}-paper.pt"
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --model "model/checkpoints/rollout/${fold}-paper.pt" \
      --protocol "$protocol" --samples 20 --bf16 --json "research/paper_variant/variant_${protocol}-${fold}.json"
  done
done
