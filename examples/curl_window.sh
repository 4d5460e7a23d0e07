#!/usr/bin/env bash
# One observation window to a running sattn server (default http://localhost:8000): two
# pedestrians, positions in metres 0.4 s apart, oldest first, the last one now; null = not seen.
set -euo pipefail
URL="${1:-http://localhost:8000}"
curl -sS --fail-with-body "$URL/v1/predict" -H 'content-type: application/json' -d '{
  "agents": [
    {"id": "p1", "positions": [[0.0, 0.0], [0.4, 0.0], [0.8, 0.05], [1.2, 0.1]]},
    {"id": "p2", "positions": [[4.0, 1.0], null, [3.2, 1.0], [2.8, 0.9]]}
  ],
  "samples": 2
}'
echo
