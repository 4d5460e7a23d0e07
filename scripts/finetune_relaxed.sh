#!/usr/bin/env bash
# Fine-tune the shipped modes checkpoints with the relaxed base (modes_train.fit_relax on the
# fold's train split, anchors refitted over it), into runs/relaxed/ARCH/FOLD.pt; resumable
# (--resume), logs beside. Two queues run side by side, one thread each. BASE=cv is the control:
# the same extra epochs with the constant-velocity base, into runs/finetune-cv/ARCH/. INIT is the
# folder of the checkpoints to start from (default model/checkpoints; the shipped relaxed ones
# started from those of commit f332f42, the recipe "final": git show
# f332f42:model/checkpoints/[ARCH/]FOLD.pt > runs/final/[ARCH/]FOLD.pt, then INIT=runs/final).
#   ARCH=social-attention EPOCHS=3 scripts/finetune_relaxed.sh "eth zara1 univ" "hotel zara2 all"
set -euo pipefail
ARCH=${ARCH:-social-attention}
EPOCHS=${EPOCHS:-3}
BASE=${BASE:-relax}
INIT=${INIT:-model/checkpoints}
dir=runs/relaxed; [ "$BASE" = relax ] || dir=runs/finetune-$BASE
case $ARCH in social-attention) sub="" ;; *) sub="$ARCH/" ;; esac
config="{\"assign\":\"anchor\",\"base\":\"$BASE\",\"neighbours\":8,\"radius_m\":6.0}"
[ "$ARCH" = social-attention ] || config="{\"assign\":\"anchor\",\"base\":\"$BASE\"}"
queue() {
  for fold in $1; do
    out="$dir/$ARCH/$fold.pt"
    mkdir -p "$dir/$ARCH"
    sattn train --arch "$ARCH" --fold "$fold" --head modes --agent-frame --epochs "$EPOCHS" \
      --stride 2 --batch 32 --lr 2e-3 --ema 0.995 --threads 1 --model-config "$config" \
      --init "$INIT/$sub$fold.pt" --out "$out" --resume >> "$dir/$ARCH/$fold.log" 2>&1
  done
}
for q in "$@"; do queue "$q" & done
wait
