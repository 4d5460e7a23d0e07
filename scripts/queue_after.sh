#!/usr/bin/env bash
# Wait for process PID to end, then run the rest of the command line: scripts/queue_after.sh PID CMD...
pid=$1; shift
while kill -0 "$pid" 2>/dev/null; do sleep 15; done
exec "$@"
