#!/usr/bin/env bash
# Anchors alone (no network), scored like the trained models: scripts/evaluate_anchors.sh FOLD...
# Builds runs/anchors/FOLD.pt (scripts/anchors_model.py; the head's config from the shipped
# checkpoint, or from $LIKE) and writes
# results/anchors_{sgan,paper}-FOLD.json, which scripts/write_results.py merges.
set -euo pipefail
cd "$(dirname "$0")/.."
for fold in "$@"; do
  # shellcheck disable=SC2086
  python scripts/anchors_model.py --fold "$fold" ${LIKE:+--like "$LIKE"}
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --model "runs/anchors/$fold.pt" --protocol "$protocol" \
      --samples 20 --json "results/anchors_${protocol}-${fold}.json"
  done
done
