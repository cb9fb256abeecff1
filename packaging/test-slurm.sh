#!/usr/bin/env bash
# A real single-node Slurm on this machine, to check packaging/cluster/ end to end: starts
# munge, slurmctld and slurmd (in the background, no systemd) on a generated slurm.conf,
# submits a small Fig. 6 protocol as a job array with submit-fig6.sh and a small `train gail`
# as its chain of stages with submit-gail.sh, waits for each merge job, and compares the
# merged outputs with the one-machine runs of the same protocols, byte for byte (`cmp`; the
# bundle's manifest aside, which holds the date, the command and the timings). Prints the job
# ids and the wall time; exits non-zero on any difference.
#
#   bash packaging/test-slurm.sh [TRAIN]     # TRAIN: the train binary (default: cargo build)
#
# Needs root (munged and slurmd) and Debian's slurm-wlm and munge (installed if missing).
# Everything it starts is stopped on exit; its files live in a temporary directory, removed
# when it passes.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/.." && pwd)"
started=$(date +%s)

for p in slurm-wlm munge; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends slurm-wlm munge
    break
  fi
done

train=${1:-}
if [ -z "$train" ]; then
  (cd "$repo" && cargo build -q -p train)
  train="${CARGO_TARGET_DIR:-$repo/target}/debug/train"
fi
train="$(cd "$(dirname "$train")" && pwd)/$(basename "$train")"

work=$(mktemp -d /tmp/lapsim-slurm.XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT

# munge: its own key, socket and state, so a machine's own munge (if any) is left alone.
mkdir -p "$work/munge" && chmod 755 "$work/munge"
dd if=/dev/urandom of="$work/munge/munge.key" bs=1 count=1024 status=none
chmod 400 "$work/munge/munge.key"
munged --force --foreground --key-file="$work/munge/munge.key" \
  --socket="$work/munge/munge.socket" --pid-file="$work/munge/munged.pid" \
  --log-file="$work/munge/munged.log" --seed-file="$work/munge/munged.seed" \
  > "$work/munge/munged.out" 2>&1 &
pids+=($!)

node=$(hostname -s)
cpus=$(nproc)
memory=$(awk '/MemTotal/ {print int($2 / 1024 * 0.8)}' /proc/meminfo)
mkdir -p "$work/state" "$work/spool"
cat > "$work/slurm.conf" <<CONF
ClusterName=lapsim-test
SlurmctldHost=$node
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$work/munge/munge.socket
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
NodeName=$node CPUs=$cpus RealMemory=$memory State=UNKNOWN
PartitionName=test Nodes=$node Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$work/slurm.conf"
sleep 1
slurmctld -D -f "$SLURM_CONF" > "$work/slurmctld.out" 2>&1 &
pids+=($!)
slurmd -D -f "$SLURM_CONF" > "$work/slurmd.out" 2>&1 &
pids+=($!)
for _ in $(seq 60); do
  sinfo -h -o %T 2>/dev/null | grep -Eq '^(idle|mixed)' && break
  sleep 1
done
if ! sinfo -h -o %T 2>/dev/null | grep -Eq '^(idle|mixed)'; then
  echo "test-slurm: the node did not come up; logs in $work" >&2
  tail -n 20 "$work"/slurmctld.log "$work"/slurmd.log >&2 || true
  trap - EXIT; cleanup; exit 1
fi
echo "test-slurm: Slurm $(sinfo -V | awk '{print $2}') up on $node ($cpus CPUs)"

# Waits for job $1 to leave the queue and prints how it ended.
wait_for() {
  for _ in $(seq 1800); do
    squeue -h -j "$1" 2>/dev/null | grep -q . || break
    sleep 1
  done
  scontrol show job "$1" 2>/dev/null | grep -o 'JobState=[A-Z_]*' | cut -d= -f2 || true
}
status=0
# Compares every file under $1 with the same under $2, but those named in $3 (a regex).
same_files() {
  local f rel
  while IFS= read -r -d '' f; do
    rel=${f#"$1"/}
    [[ "$rel" =~ $3 ]] && continue
    if cmp "$f" "$2/$rel"; then echo "  identical: $rel"; else status=1; fi
  done < <(find "$1" -type f -print0 | sort -z)
}

# train fig6: a job array of 3 units and the merge.
protocol=(--tasks T1,T9 --seeds 2 --episodes 16)
units=3
"$train" fig6 --out "$work/one-machine" --threads 2 "${protocol[@]}" > /dev/null 2>&1
ids=$(TRAIN="$train" SBATCH_ARGS="--cpus-per-task=1" \
  "$repo/packaging/cluster/submit-fig6.sh" "$units" 2 "$work/cluster" "${protocol[@]}")
echo "test-slurm: submitted: $ids"
state=$(wait_for "${ids##* }")
for log in "$work"/cluster/fig6-unit-*.log; do
  echo "  $(basename "$log"): $(tail -n 1 "$log")"
done
echo "test-slurm: merge job ${ids##* } ended $state: $(tail -n 1 "$work"/cluster/fig6-merge-*.log)"
same_files "$work/one-machine" "$work/cluster" '^(fig6_timing\.json|fig6-.*)$'
[ "$state" = COMPLETED ] || status=1

# train gail: its PPO stage in 3 units, the train stage, the evaluation in 2 units, the merge.
echo '{"ppo_seeds": 2, "bc_epochs": 3, "skill": {"steps": 300}}' > "$work/gail-config.json"
protocol=(--tasks T0,T9 --seed 3 --rounds 2 --ppo-episodes 32 --config "$work/gail-config.json")
"$train" gail --bundle "$work/gail-one/bundle" --figures "$work/gail-one/figures" \
  --threads 2 "${protocol[@]}" > /dev/null 2>&1
ids=$(TRAIN="$train" SBATCH_ARGS="--cpus-per-task=1" GAIL_FIGURES="$work/gail-cluster/figures" \
  "$repo/packaging/cluster/submit-gail.sh" 3 2 2 "$work/gail-cluster" "${protocol[@]}")
echo "test-slurm: submitted: $ids"
state=$(wait_for "${ids##* }")
for log in "$work"/gail-cluster/gail-*.log; do
  echo "  $(basename "$log"): $(tail -n 1 "$log")"
done
echo "test-slurm: merge job ${ids##* } ended $state"
same_files "$work/gail-one" "$work/gail-cluster" '^bundle/manifest\.json$'
[ "$state" = COMPLETED ] || status=1

if [ $status = 0 ]; then
  echo "test-slurm: passed, $(( $(date +%s) - started )) s in all"
  rm -rf "$work"
else
  echo "test-slurm: FAILED, $(( $(date +%s) - started )) s in all (files and logs in $work)"
fi
exit $status
