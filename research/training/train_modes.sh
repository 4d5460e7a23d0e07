#!/usr/bin/env bash
# Train modes-head checkpoints with the shipped recipe (chosen on val: research/modes_search/modes_search.md,
# "relaxed-scratch25", then 40 epochs: research/nested_val/nested_val.md): agent frame, relaxed base, winner
# by anchor, EMA 0.995, 40 epochs (Social Attention 50; EPOCHS sets all) at stride 2, batch 32,
# lr 2e-3; Social Attention with the served neighbourhood (8 nearest within 6 m). Into
# OUT/ARCH/FOLD.pt (OUT runs/scratch), resumable (--resume), logs beside; each argument is a
# queue of ARCH:FOLD, and the queues run side by side, one torch thread each.
# BASE=cv trains with the constant-velocity base; INIT=FOLDER starts each from
# FOLDER/ARCH/FOLD.pt, or FOLDER/[ARCH/]FOLD.pt as in model/checkpoints (sattn train --init;
# research/modes_search/finetune_relaxed.sh, research/time_base/finetune_rate.sh). EXTRA: more sattn
# train arguments; CONFIG: more ModelConfig fields, as JSON members (research/nested_val/nested_val.sh).
#   research/training/train_modes.sh "social-attention:eth lstm:eth" "social-attention:hotel"
set -euo pipefail
EPOCHS=${EPOCHS:-}
BASE=${BASE:-relax}
OUT=${OUT:-runs/scratch}
INIT=${INIT:-}
EXTRA=${EXTRA:-}
CONFIG=${CONFIG:-}
queue() {
  for job in $1; do
    arch=${job%%:*}
    fold=${job#*:}
    epochs=${EPOCHS:-40}
    [ -z "$EPOCHS" ] && [ "$arch" = social-attention ] && epochs=50
    config="\"assign\":\"anchor\",\"base\":\"$BASE\""
    [ "$arch" = social-attention ] && config="$config,\"neighbours\":8,\"radius_m\":6.0"
    config="{$config${CONFIG:+,$CONFIG}}"
    init=()
    if [ -n "$INIT" ]; then  # INIT/ARCH/FOLD.pt, else the layout of model/checkpoints
      sub="$arch/"; [ "$arch" = social-attention ] && [ ! -e "$INIT/$arch/$fold.pt" ] && sub=""
      init=(--init "$INIT/$sub$fold.pt")
    fi
    mkdir -p "$OUT/$arch"
    sattn train --arch "$arch" --fold "$fold" --head modes --agent-frame --epochs "$epochs" \
      --stride 2 --batch 32 --lr 2e-3 --ema 0.995 --threads 1 --model-config "$config" \
      "${init[@]}" $EXTRA --out "$OUT/$arch/$fold.pt" --resume >> "$OUT/$arch/$fold.log" 2>&1
  done
}
for q in "$@"; do queue "$q" & done
wait
