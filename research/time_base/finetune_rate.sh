#!/usr/bin/env bash
# A recipe tried and not shipped (research/nested_val/nested_val.md, "Two time bases": better on the sgan
# val at both time bases, worse on the paper protocol's val and test). It continues the
# checkpoints of research/training/train_modes.sh (INIT, default runs/long40) for 10 epochs on a root whose
# train and val splits also hold every file at the time base of the sgan split's biwi_eth, steps
# of 10 / 6 of their own (research/time_base/rate_data.py, runs/rate/datav): the base and anchors are
# refitted over both, and the epoch kept is the best on val at both time bases. Into
# OUT/ARCH/FOLD.pt (default runs/rate/ft), resumable, logs beside; each argument is a queue of
# ARCH:FOLD, side by side, one torch thread each.
#   research/time_base/finetune_rate.sh "social-attention:eth social-attention:zara2" "lstm:hotel"
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA=${DATA:-runs/rate/datav}
[ -d "$DATA" ] || python research/time_base/rate_data.py --out "$DATA" --splits train val
OUT=${OUT:-runs/rate/ft} EPOCHS=${EPOCHS:-10} INIT=${INIT:-runs/long40} \
  EXTRA="--data $DATA ${EXTRA:-}" exec research/training/train_modes.sh "$@"
