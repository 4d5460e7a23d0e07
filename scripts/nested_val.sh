#!/usr/bin/env bash
# Choose among recipes on scenes the models never trained on (scripts/nested_data.py): each
# recipe trains the given ARCH (default lstm) on every fold's train split less one more scene,
# selected and scored on that scene. Into runs/nested/RECIPE/ARCH/FOLD.pt, resumable, logs
# beside; then the table (scripts/nested_table.py). Recipes (the shipped one plus):
#   shipped  scripts/train_modes.sh as is
#   reg      weight decay 1e-4, dropout 0.1 on the head, speed scaling 0.2
#   reg-noscale  weight decay 1e-4, dropout 0.1 on the head
#   scale    speed scaling 0.2 alone
#   scripts/nested_val.sh [ARCH] [RECIPE...]
set -euo pipefail
ARCH=${1:-lstm}
shift || true
RECIPES=${*:-shipped reg reg-noscale scale}
python scripts/nested_data.py --out runs/nested/data > /dev/null
run() {  # recipe, then the folds of one queue
  local recipe=$1 extra="" config=""
  shift
  case $recipe in
    shipped) ;;
    reg) extra="--weight-decay 1e-4 --speed-scale 0.2"; config='"mode_dropout":0.1' ;;
    reg-noscale) extra="--weight-decay 1e-4"; config='"mode_dropout":0.1' ;;
    scale) extra="--speed-scale 0.2" ;;
    *) echo "unknown recipe $recipe" >&2; exit 2 ;;
  esac
  jobs=""
  for fold in "$@"; do jobs="$jobs $ARCH:$fold"; done
  OUT=runs/nested/$recipe EXTRA="--data runs/nested/data $extra" CONFIG=$config \
    scripts/train_modes.sh "$jobs"
}
for recipe in $RECIPES; do
  run "$recipe" eth univ zara2 &
  run "$recipe" hotel zara1
  wait
done
python scripts/nested_table.py --arch "$ARCH" $RECIPES
