#!/usr/bin/env bash
# Re-evaluate the shipped Social Attention modes checkpoints (after a change to their config, such
# as scripts/set_neighbourhood.py) on test, both protocols, and put their numbers into
# results/modes_{sgan,paper}-FOLD.json beside the baselines' (which are unchanged):
#   scripts/evaluate_sa_modes.sh FOLD...
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p runs/eval
for fold in "$@"; do
  for protocol in sgan paper; do
    out=runs/eval/sa_modes_${protocol}-${fold}.json
    sattn evaluate --fold "$fold" --arch social-attention --protocol "$protocol" --samples 20 \
      --json "$out"
    python - "$out" "results/modes_${protocol}-${fold}.json" "$fold" <<'PY'
import json, sys
new, path, fold = json.load(open(sys.argv[1])), sys.argv[2], sys.argv[3]
old = json.load(open(path))
old["folds"][fold]["social-attention"] = new["folds"][fold]["social-attention"]
if "mean" in old and "mean" in new:
    old["mean"]["social-attention"] = new["mean"]["social-attention"]
open(path, "w").write(json.dumps(old, indent=2) + "\n")
PY
  done
done
