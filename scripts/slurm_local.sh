#!/usr/bin/env bash
# A real one-node Slurm on this machine, for the tests of `dpsac sweep --backend slurm`:
#   scripts/slurm_local.sh start DIR   install slurm-wlm and munge where it can (root with apt-get), write a
#                                      one-node configuration for this machine (its cores and memory) into DIR,
#                                      start munged, slurmctld and slurmd, and wait until the node is idle
#   scripts/slurm_local.sh stop DIR    stop the daemons started by `start DIR`
# After `start`, point Slurm's commands at the cluster with: export SLURM_CONF=DIR/slurm.conf
# Everything (configuration, spool, logs, pid files, munge's socket) lives under DIR. Exit code 3 means Slurm
# cannot be started here (not root, or no apt-get to install it), with the reason on stderr.
set -euo pipefail
cmd=${1:?usage: slurm_local.sh start|stop DIR}
dir=${2:?usage: slurm_local.sh start|stop DIR}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)

stop() {
  for daemon in slurmd slurmctld munged; do
    if [ -f "$dir/$daemon.pid" ]; then
      kill "$(cat "$dir/$daemon.pid")" 2>/dev/null || true
    fi
  done
  for daemon in slurmd slurmctld munged; do
    for _ in $(seq 50); do
      [ -f "$dir/$daemon.pid" ] && kill -0 "$(cat "$dir/$daemon.pid")" 2>/dev/null || break
      sleep 0.1
    done
    rm -f "$dir/$daemon.pid"
  done
}

if [ "$cmd" = stop ]; then
  stop
  exit 0
fi
[ "$cmd" = start ] || { echo "slurm_local.sh: unknown command '$cmd' (start or stop)" >&2; exit 2; }

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
    echo "slurm_local.sh: Slurm is not installed and cannot be installed here (needs root and apt-get)" >&2
    exit 3
  fi
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null; } ||
    { echo "slurm_local.sh: apt-get could not install slurm-wlm and munge" >&2; exit 3; }
fi
if [ "$(id -u)" != 0 ]; then
  echo "slurm_local.sh: starting slurmd needs root" >&2
  exit 3
fi

host=$(hostname -s)
cpus=$(nproc)
mem_mb=$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
mkdir -p "$dir/spool/ctld" "$dir/spool/d" "$dir/munge" "$dir/log"
chown munge:munge "$dir/munge"
chmod 755 "$dir/munge"  # munged needs its socket directory reachable by all, and not writable but by itself
chmod 755 "$dir"  # munged, as its own user, must reach its socket directory
if ! runuser -u munge -- test -x "$dir"; then
  echo "slurm_local.sh: munged (user munge) cannot reach $dir: give every directory above it o+x" >&2
  exit 3
fi
[ -f "$dir/munge/munge.key" ] || { dd if=/dev/urandom bs=1 count=1024 of="$dir/munge/munge.key" 2>/dev/null; }
chown munge:munge "$dir/munge/munge.key"
chmod 400 "$dir/munge/munge.key"

cat > "$dir/slurm.conf" <<EOF
# one node, this machine; written by scripts/slurm_local.sh
ClusterName=dpsac-local
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=${DPSAC_SLURMCTLD_PORT:-6817}
SlurmdPort=${DPSAC_SLURMD_PORT:-6818}
AuthType=auth/munge
# cred_expire: a requeued job may start again after this many seconds (default 120)
AuthInfo=socket=$dir/munge/munge.socket,cred_expire=10
CredType=cred/munge
StateSaveLocation=$dir/spool/ctld
SlurmdSpoolDir=$dir/spool/d
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
SchedulerParameters=defer_batch
MpiDefault=none
ReturnToService=2
JobRequeue=1
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
JobAcctGatherType=jobacct_gather/none
SlurmctldTimeout=30
SlurmdTimeout=30
KillWait=10
MinJobAge=30
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF

stop  # daemons of an earlier start into the same DIR
runuser -u munge -- munged --socket="$dir/munge/munge.socket" --key-file="$dir/munge/munge.key" \
  --pid-file="$dir/munge/munged.pid" --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/munged.seed"
cp "$dir/munge/munged.pid" "$dir/munged.pid"
export SLURM_CONF="$dir/slurm.conf"
slurmctld -c  # a clean state: no jobs of an earlier cluster
slurmd
for _ in $(seq 120); do
  state=$(sinfo -h -n "$host" -o %T 2>/dev/null || true)
  [ "$state" = idle ] && { echo "slurm_local.sh: node $host idle ($cpus CPUs, $mem_mb MB); export SLURM_CONF=$dir/slurm.conf"; exit 0; }
  sleep 0.5
done
echo "slurm_local.sh: the node did not become idle (state: '${state:-unknown}'); logs in $dir/log" >&2
stop
exit 3
