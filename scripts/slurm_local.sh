#!/usr/bin/env bash
# A single-node Slurm on this machine, all on localhost, for the Slurm test (tests/slurm.rs) and for
# trying scripts/slurm_campaign.sh without a cluster: munge, slurmctld and slurmd from the
# distribution's packages, configured in $CMT_SLURM_DIR (default /tmp/cmt-slurm; nothing in /etc/slurm
# is touched).
#
#   scripts/slurm_local.sh up     install what is missing (apt-get; needs root), write the configuration,
#                                 start munged, slurmctld and slurmd unless they already answer, wait for
#                                 the node to be idle; the last line printed is `export SLURM_CONF=...`
#   scripts/slurm_local.sh down   stop the slurmctld and slurmd started from that configuration
#
# Then, in the same shell:  export SLURM_CONF=$CMT_SLURM_DIR/slurm.conf; sinfo; sbatch ...
# The controller and the node daemon listen on ports 6917 and 6918, not Slurm's defaults, so they do
# not collide with a Slurm already installed on the machine.
set -euo pipefail
dir=${CMT_SLURM_DIR:-/tmp/cmt-slurm}
conf=$dir/slurm.conf
host=$(hostname -s)
export SLURM_CONF=$conf

die() { echo "slurm_local.sh: $*" >&2; exit 1; }

install_missing() {
  local missing=()
  command -v munged >/dev/null || missing+=(munge)
  command -v slurmctld >/dev/null || missing+=(slurmctld)
  command -v slurmd >/dev/null || missing+=(slurmd)
  command -v sbatch >/dev/null || missing+=(slurm-client)
  [ ${#missing[@]} -eq 0 ] && return
  [ "$(id -u)" -eq 0 ] || die "needs root to install ${missing[*]} (apt-get)"
  echo "installing ${missing[*]}" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

start_munge() {
  if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then return; fi
  [ -s /etc/munge/munge.key ] || {
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 2>/dev/null
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
  }
  mkdir -p /run/munge
  chown munge:munge /run/munge
  runuser -u munge -- /usr/sbin/munged
  for _ in $(seq 50); do
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && return
    sleep 0.1
  done
  die "munged does not answer"
}

write_conf() {
  mkdir -p "$dir/state" "$dir/spool" "$dir/log"
  # this node as slurmd sees it (CPUs, sockets, cores, memory), reachable on the loopback address
  local node
  node=$(slurmd -C | head -1)
  cat >"$conf" <<EOF
ClusterName=cmt-local
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=6917
SlurmdPort=6918
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
MinJobAge=600
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

up() {
  install_missing
  [ "$(id -u)" -eq 0 ] || die "needs root to start munged, slurmctld and slurmd"
  start_munge
  # without its configuration file a Slurm client looks for one in DNS, slowly
  [ -f "$conf" ] || write_conf
  if ! scontrol ping 2>/dev/null | grep -q "is UP"; then
    write_conf
    slurmctld -f "$conf"
  fi
  for _ in $(seq 100); do scontrol ping 2>/dev/null | grep -q "is UP" && break; sleep 0.1; done
  scontrol ping | grep -q "is UP" || die "slurmctld does not answer (see $dir/log/slurmctld.log)"
  if ! pgrep -f "slurmd -f $conf" >/dev/null; then
    slurmd -f "$conf"
  fi
  local state=""
  for _ in $(seq 150); do
    state=$(sinfo -h -n "$host" -o %t 2>/dev/null | head -1)
    case $state in
      idle|mix|alloc) break ;;
      down*|drain*) scontrol update nodename="$host" state=resume 2>/dev/null || true ;;
    esac
    sleep 0.2
  done
  case $state in
    idle|mix|alloc) ;;
    *) die "node $host is '$state', not idle (see $dir/log/slurmd.log)" ;;
  esac
  echo "single-node Slurm up: node $host ($state), configuration $conf" >&2
  echo "export SLURM_CONF=$conf"
}

down() {
  for d in slurmd slurmctld; do
    [ -f "$dir/$d.pid" ] && kill "$(cat "$dir/$d.pid")" 2>/dev/null || true
  done
}

case ${1:-} in
  up) up ;;
  down) down ;;
  *) echo "usage: $0 up|down" >&2; exit 2 ;;
esac
