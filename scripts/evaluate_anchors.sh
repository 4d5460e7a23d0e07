#!/usr/bin/env bash
# Anchors alone (no network), scored like the trained models: scripts/evaluate_anchors.sh FOLD...
# Builds runs/anchors/FOLD.pt (scripts/anchors_model.py; the head's config from the shipped
# checkpoint, or from $LIKE) and writes
# results/anchors_{sgan,paper}-FOLD.json, which scripts/write_results.py merges.
# BASE=relax: the relaxed path fitted to train plus its anchors, the whole prior of a relaxed
# checkpoint with no network (runs/anchors-relaxed/, results/anchors_relaxed_{sgan,paper}-FOLD.json).
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${BASE:-cv}
dir=runs/anchors; prefix=anchors
if [ "$BASE" = relax ]; then dir=runs/anchors-relaxed; prefix=anchors_relaxed; fi
for fold in "$@"; do
  # shellcheck disable=SC2086
  python scripts/anchors_model.py --fold "$fold" --base "$BASE" --out "$dir" ${LIKE:+--like "$LIKE"}
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --model "$dir/$fold.pt" --protocol "$protocol" \
      --samples 20 --json "results/${prefix}_${protocol}-${fold}.json"
  done
done
