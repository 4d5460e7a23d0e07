#!/usr/bin/env bash
# Ship one fold's trained rollout-head checkpoint and evaluate it: research/training/evaluate_fold.sh FOLD
# Writes results/{sgan,sgan_fp32,paper}-FOLD.json, which scripts/write_results.py merges.
set -euo pipefail
cd "$(dirname "$0")/../.."
fold=$1
mkdir -p results model/checkpoints/rollout
cp "runs/${fold}.pt" "model/checkpoints/rollout/${fold}.pt"
sattn evaluate --fold "$fold" --head rollout --protocol sgan --samples 20 --bf16 --json "results/sgan-${fold}.json"
sattn evaluate --fold "$fold" --head rollout --protocol sgan --samples 0 --json "results/sgan_fp32-${fold}.json"
sattn evaluate --fold "$fold" --head rollout --protocol paper --samples 20 --bf16 --json "results/paper-${fold}.json"
