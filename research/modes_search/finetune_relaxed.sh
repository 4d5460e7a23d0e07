#!/usr/bin/env bash
# Fine-tune the shipped modes checkpoints with the relaxed base (modes_train.fit_relax on the
# fold's train split, anchors refitted over it), into runs/relaxed/ARCH/FOLD.pt; resumable
# (--resume), logs beside. Two queues run side by side, one thread each. BASE=cv is the control:
# the same extra epochs with the constant-velocity base, into runs/finetune-cv/ARCH/. INIT is the
# folder of the checkpoints to start from (default model/checkpoints; the searched fine-tunes
# started from those of commit f332f42, the recipe "final": git show
# f332f42:model/checkpoints/[ARCH/]FOLD.pt > runs/final/[ARCH/]FOLD.pt, then INIT=runs/final).
# It is research/training/train_modes.sh with 3 epochs and --init.
#   ARCH=social-attention EPOCHS=3 research/modes_search/finetune_relaxed.sh "eth zara1 univ" "hotel zara2 all"
set -euo pipefail
ARCH=${ARCH:-social-attention}
BASE=${BASE:-relax}
out=runs/relaxed; [ "$BASE" = relax ] || out=runs/finetune-$BASE
queues=()
for q in "$@"; do
  jobs=""
  for fold in $q; do jobs="$jobs $ARCH:$fold"; done
  queues+=("$jobs")
done
EPOCHS=${EPOCHS:-3} INIT=${INIT:-model/checkpoints} OUT=$out BASE=$BASE \
  exec "$(dirname "$0")/../training/train_modes.sh" "${queues[@]}"
