#!/usr/bin/env bash
# Run every config/ scenario with `cmt sim` and check each run directory with the independent checker
# (../shared/tools/check_run.py). Usage: scripts/check_scenarios.sh [path/to/cmt]
set -uo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/cmt}
checker=../shared/tools/check_run.py
[ -x "$bin" ] || cargo build --release
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fails=0
for f in config/*.toml; do
  n=$(basename "$f" .toml)
  "$bin" sim "$f" --out "$tmp/$n" >/dev/null
  rc=$?
  if [ $rc -ne 0 ]; then echo "FAIL $n: cmt sim exit $rc"; fails=$((fails+1)); continue; fi
  if [ -f "$checker" ]; then
    line=$(python3 "$checker" "$f" "$tmp/$n" | tail -n 1)
    echo "$line"
    case "$line" in OK*) ;; *) fails=$((fails+1));; esac
  else
    echo "checked $n (checker not present)"
  fi
done
echo "$fails scenario(s) failed"
[ $fails -eq 0 ]
