#!/usr/bin/env bash
# Brings up a single-node Slurm cluster on this machine for the sweep tests (tests/slurm.rs): installs
# Debian's slurmctld, slurmd, slurm-client and munge (apt-get, needs root), writes a slurm.conf with one
# partition `debug` holding this host, and starts munged, slurmctld and slurmd. Everything it writes and
# the pid files of the daemons it started live in $SPIKEDRIVE_SLURM_DIR (default /tmp/spikedrive-slurm);
# scripts/stop-slurm.sh stops exactly those daemons. Prints the variable the Slurm clients need;
# source it: `eval "$(scripts/setup-slurm.sh)"`.
set -euo pipefail
DIR=${SPIKEDRIVE_SLURM_DIR:-/tmp/spikedrive-slurm}
say() { echo "setup-slurm: $*" >&2; }
fail() { say "$*"; exit 1; }

[ "$(id -u)" -eq 0 ] || fail "needs root (installs packages and runs slurmd, which starts jobs as their users)"
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null \
    || ! command -v munged >/dev/null; then
    say "installing slurmctld slurmd slurm-client munge"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update >&2 || fail "apt-get update failed"
    apt-get install -y --no-install-recommends slurmctld slurmd slurm-client munge >&2 \
        || fail "apt-get install slurmctld slurmd slurm-client munge failed"
fi
for pid in "$DIR"/*.pid; do
    [ -f "$pid" ] && kill -0 "$(cat "$pid")" 2>/dev/null \
        && fail "a daemon from an earlier setup is still running ($pid); run scripts/stop-slurm.sh first"
done
rm -rf "$DIR"
mkdir -p "$DIR"/{state,spool,log}

# munge: the key from the package (created by its postinst), else a fresh one; one munged per machine,
# reused when one is already serving the default socket.
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
fi
if ! munge -n </dev/null >/dev/null 2>&1; then
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    runuser -u munge -- munged --pid-file=/run/munge/munged.pid >&2 || fail "munged did not start"
    cp /run/munge/munged.pid "$DIR/munged.pid"
fi

HOST=$(hostname -s)
CPUS=$(nproc)
MEM_MB=$(awk '/MemTotal/ { print int($2 / 1024 * 0.8) }' /proc/meminfo)
cat >"$DIR/slurm.conf" <<EOF
# Written by scripts/setup-slurm.sh: a one-node cluster for tests.
ClusterName=spikedrive-test
SlurmctldHost=$HOST
SlurmUser=root
AuthType=auth/munge
# Requeued jobs wait out the credential lifetime before they start again (120 s by default).
AuthInfo=cred_expire=10
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
# Schedule within seconds (a test cluster has no load to protect).
SchedulerParameters=sched_interval=2,bf_interval=1
MpiDefault=none
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
KillWait=30
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$DIR/slurm.conf
slurmctld -f "$SLURM_CONF" >&2 || fail "slurmctld did not start (log: $DIR/log/slurmctld.log)"
slurmd -f "$SLURM_CONF" >&2 || fail "slurmd did not start (log: $DIR/log/slurmd.log)"
for _ in $(seq 60); do
    if [ "$(sinfo -h -n "$HOST" -o %T 2>/dev/null)" = idle ]; then
        say "node $HOST is up ($CPUS CPUs, partition debug)"
        echo "export SLURM_CONF=$SLURM_CONF"
        exit 0
    fi
    sleep 1
done
fail "node $HOST did not become idle within 60 s: $(sinfo -h 2>&1) (logs: $DIR/log)"
