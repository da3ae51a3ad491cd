#!/usr/bin/env bash
# Stops the daemons scripts/setup-slurm.sh started (slurmd, slurmctld and munged when it started one),
# by the pid files in $SPIKEDRIVE_SLURM_DIR (default /tmp/spikedrive-slurm), and removes that folder.
# Safe to run when nothing is running.
set -uo pipefail
DIR=${SPIKEDRIVE_SLURM_DIR:-/tmp/spikedrive-slurm}
status=0
for name in slurmd slurmctld munged; do
    file=$DIR/$name.pid
    [ -f "$file" ] || continue
    pid=$(cat "$file")
    if kill -0 "$pid" 2>/dev/null; then
        kill -TERM "$pid"
        for _ in $(seq 100); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        if kill -0 "$pid" 2>/dev/null; then
            echo "stop-slurm: $name ($pid) ignored SIGTERM for 10 s; killing it" >&2
            kill -KILL "$pid" || status=1
        fi
    fi
    rm -f "$file"
done
rm -rf "$DIR"
exit $status
