#!/usr/bin/env bash
# The GPU check, one short run (about 4 minutes on a GPU; installs nothing beyond the README's
# setup): the model bench (crowd scale, dense against neighbourhoods, fp32 and bf16) and the load
# bench (1000 sessions x 20 pedestrians, one frame per 0.4 s step, fp32 then bf16), on CUDA.
#   research/gpu/gpu_bench.sh                  # writes research/gpu/{bench,load,load_bf16}.{json,md}
#   DEVICE=cpu CROWD="5 20 128" SESSIONS=32 SECONDS_=6 research/gpu/gpu_bench.sh   # the same on a CPU
set -euo pipefail
cd "$(dirname "$0")/../.."
DEVICE=${DEVICE:-cuda}
SESSIONS=${SESSIONS:-1000}
SECONDS_=${SECONDS_:-15}
CROWD=${CROWD:-5 10 20 50 128 256 512}
OUT=${OUT:-research/gpu}
mkdir -p "$OUT"
python - "$DEVICE" <<'PY'
import sys, torch
dev = sys.argv[1]
print(f"torch {torch.__version__}, device {dev}:",
      torch.cuda.get_device_name(0) if dev == "cuda" else "cpu", flush=True)
if dev == "cuda" and not torch.cuda.is_available():
    sys.exit("no CUDA device")
PY
# shellcheck disable=SC2086  # (CROWD is a list of numbers)
timeout 150 sattn bench model --device "$DEVICE" --crowd $CROWD --agents 20 --batches 1 32 \
  --repeats 10 --json "$OUT/bench.json" > "$OUT/bench.md"
for precision in fp32 bf16; do
  flag=""; name=load
  if [ "$precision" = bf16 ]; then flag=--bf16; name=load_bf16; fi
  timeout 120 sattn bench load --device "$DEVICE" $flag --sessions "$SESSIONS" --agents 20 \
    --window-agents 0 --rate 2.5 --seconds "$SECONDS_" --batching on --capacity --calls 0 \
    --json "$OUT/$name.json" > "$OUT/$name.md"
done
cat "$OUT/bench.md" "$OUT/load.md" "$OUT/load_bf16.md"
