#!/usr/bin/env bash
# Choose among recipes on scenes the models never trained on (research/nested_val/nested_data.py): each
# recipe trains the given ARCH (default lstm) on every fold's train split less one more scene,
# selected and scored on that scene. Into runs/nested/RECIPE/ARCH/FOLD.pt, resumable, logs
# beside; then the tables (research/nested_val/nested_table.py; research/nested_val/nested_val.md). Recipes:
#   e25          research/training/train_modes.sh at 25 epochs (shipped before)
#   reg          weight decay 1e-4, dropout 0.1 on the head, speed scaling 0.2
#   reg-noscale  weight decay 1e-4, dropout 0.1 on the head
#   scale        speed scaling 0.2 alone
#   e40, e50     40 or 50 epochs (shipped: 40, Social Attention 50): the e25 runs continued
#                (run e25 first)
#   a50          50 epochs, the last 10 annealed (--decay-epochs 10): the e25 runs continued
#   cvbase       the constant-velocity base (BASE=cv)
#   rate-e40     40 epochs on train splits that also hold every file at biwi_eth's time base
#                (research/time_base/rate_data.py into runs/nested/rate)
#   rate-ft      research/time_base/finetune_rate.sh's recipe (tried, not shipped): the e40 runs (Social
#                Attention's e50) continued 10 epochs on runs/nested/rate (run those first),
#                selected, as every nested run, on the held-out scene at its own time base
#   research/nested_val/nested_val.sh [ARCH] [RECIPE...]
set -euo pipefail
ARCH=${1:-lstm}
shift || true
RECIPES=${*:-e25 reg reg-noscale scale e40 cvbase}
python research/nested_val/nested_data.py --out runs/nested/data > /dev/null
case " $RECIPES " in *" rate-"*)  # (built once: a run of another ARCH may be reading it)
  [ -d runs/nested/rate ] ||
    python research/time_base/rate_data.py --data runs/nested/data --out runs/nested/rate > /dev/null ;;
esac
run() {  # recipe, then the folds of one queue
  local recipe=$1 extra="" config="" epochs=25 base=relax data=runs/nested/data init=""
  shift
  case $recipe in
    e25) ;;
    reg) extra="--weight-decay 1e-4 --speed-scale 0.2"; config='"mode_dropout":0.1' ;;
    reg-noscale) extra="--weight-decay 1e-4"; config='"mode_dropout":0.1' ;;
    scale) extra="--speed-scale 0.2" ;;
    e40) epochs=40 ;;
    e50) epochs=50 ;;
    a50) epochs=50; extra="--decay-epochs 10" ;;
    cvbase) base=cv ;;
    rate-e40) epochs=40; data=runs/nested/rate ;;
    rate-ft) epochs=10; data=runs/nested/rate; init=runs/nested/e40
      if [ "$ARCH" = social-attention ]; then init=runs/nested/e50; fi ;;
    *) echo "unknown recipe $recipe" >&2; exit 2 ;;
  esac
  local jobs=""
  for fold in "$@"; do
    jobs="$jobs $ARCH:$fold"
    if [ "$recipe" != "${recipe#[ea][45]0}" ] && [ ! -e "runs/nested/$recipe/$ARCH/$fold.pt.resume.pt" ]
    then
      mkdir -p "runs/nested/$recipe/$ARCH"
      cp "runs/nested/e25/$ARCH/$fold".{pt,log,pt.resume.pt} "runs/nested/$recipe/$ARCH/"
    fi
  done
  OUT=runs/nested/$recipe EPOCHS=$epochs BASE=$base EXTRA="--data $data $extra" INIT=$init \
    CONFIG=$config research/training/train_modes.sh "$jobs"
}
for recipe in $RECIPES; do
  run "$recipe" eth univ zara2 &
  run "$recipe" hotel zara1
  wait
done
python research/nested_val/nested_table.py --arch "$ARCH" $RECIPES
