#!/usr/bin/env bash
# The modes-head recipe search on val (resumable: each run continues from its .resume.pt, a run
# already finished is skipped): for each named recipe and fold, train into runs/search/NAME/FOLD.pt
# and evaluate it on the fold's val split into runs/search/NAME/FOLD.val.json.
#   ARCH=lstm EPOCHS=8 THREADS=1 research/modes_search/search_modes.sh frame:"--agent-frame" world:""
set -euo pipefail
ARCH=${ARCH:-lstm}
EPOCHS=${EPOCHS:-8}
FOLDS=${FOLDS:-"eth hotel univ zara1 zara2"}
THREADS=${THREADS:-0}
for spec in "$@"; do
  name=${spec%%:*}
  flags=${spec#*:}
  mkdir -p "runs/search/$ARCH-$name"
  for fold in $FOLDS; do
    out="runs/search/$ARCH-$name/$fold.pt"
    if [ -f "runs/search/$ARCH-$name/$fold.val.json" ]; then continue; fi
    # shellcheck disable=SC2086
    sattn train --arch "$ARCH" --fold "$fold" --head modes --epochs "$EPOCHS" --stride 2 \
      --batch 32 --lr 2e-3 --threads "$THREADS" $flags --out "$out" --resume >> "runs/search/$ARCH-$name/$fold.log" 2>&1
    sattn evaluate --model "$out" --arch "$ARCH" --fold "$fold" --split val --samples 20 \
      --json "runs/search/$ARCH-$name/$fold.val.json" >> "runs/search/$ARCH-$name/$fold.log" 2>&1
  done
done
