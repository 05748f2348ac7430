#!/usr/bin/env bash
# Example: a `cmt campaign` as a Slurm job array, one shard per array task, then a merge job.
#
#   scripts/slurm_campaign.sh BASE.toml N SEED OUT [SHARDS]
#
# submits SHARDS (default 16) array tasks, task K running
#   cmt campaign BASE.toml --n N --seed SEED --shard K/SHARDS --out OUT/shard-K --jobs $SLURM_CPUS_PER_TASK
# with the per-case scratch run directories on node-local disk ($TMPDIR), and a merge job that starts when
# every task has finished (afterany: a shard that found a property violation exits 1, and its results
# still belong in the merge):
#   cmt campaign merge --out OUT/merged OUT/shard-0 … OUT/shard-(SHARDS-1)
# The merged OUT/merged/campaign.json equals that of one unsharded run except for its run_info key.
# Case i belongs to shard i mod SHARDS, so shards are balanced whatever N is.
#
# Set CMT to the cmt binary (default: target/release/cmt of this checkout, built first), and pass
# extra sbatch options in SBATCH_OPTS (partition, account, time limit...). Run with DRY_RUN=1 to print
# the sbatch commands instead of submitting them.
set -euo pipefail
if [ $# -lt 4 ]; then
  echo "usage: $0 BASE.toml N SEED OUT [SHARDS]" >&2
  exit 2
fi
# paths are the caller's (relative to where the script is started), resolved before moving to the
# checkout, where the default binary is built and the jobs start
[ -f "$1" ] || { echo "$1: no such file" >&2; exit 2; }
base=$(realpath "$1"); n=$2; seed=$3; out=$(realpath -m "$4"); shards=${5:-16}
if [ -n "${CMT:-}" ]; then cmt=$(realpath "$(command -v "$CMT")"); fi
cd "$(dirname "$0")/.."
cmt=${cmt:-$PWD/target/release/cmt}
if [ -z "${CMT:-}" ] && [ -z "${DRY_RUN:-}" ]; then cargo build --release; fi
"$cmt" validate "$base" >/dev/null || { echo "$base is not a valid scenario" >&2; exit 2; }
mkdir -p "$out/logs"
cpus=${CPUS_PER_TASK:-8}
# `sbatch --parsable` prints the job id, followed by `;CLUSTER` on a multi-cluster installation
submit() {
  if [ -n "${DRY_RUN:-}" ]; then echo "sbatch $*" >&2; echo 1; return; fi
  local id
  id=$(sbatch --parsable "$@")
  echo "${id%%;*}"
}

array=$(submit ${SBATCH_OPTS:-} \
  --job-name=cmt-campaign --array=0-$((shards - 1)) --cpus-per-task="$cpus" \
  --output="$out/logs/shard-%a.log" \
  --wrap="\"$cmt\" campaign \"$base\" --n $n --seed $seed --shard \${SLURM_ARRAY_TASK_ID}/$shards \
          --out \"$out/shard-\${SLURM_ARRAY_TASK_ID}\" --jobs \${SLURM_CPUS_PER_TASK:-$cpus} \
          --scratch \"\${TMPDIR:-/tmp}\"; rc=\$?; [ \$rc -le 1 ] || exit \$rc")

dirs=$(for k in $(seq 0 $((shards - 1))); do printf '"%s" ' "$out/shard-$k"; done)
merge=$(submit ${SBATCH_OPTS:-} \
  --job-name=cmt-campaign-merge --dependency=afterany:"$array" --cpus-per-task=2 \
  --output="$out/logs/merge.log" \
  --wrap="\"$cmt\" campaign merge --out \"$out/merged\" $dirs")

echo "submitted shards as job $array and the merge as job $merge; results in $out/merged/CAMPAIGN.md"
