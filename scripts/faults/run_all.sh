#!/usr/bin/env bash
# Run every fault-injection case (or those named) against `cmt run` and print the table:
# fault, when injected, detected after, response, properties kept, rejoined. Exit non-zero when any
# expectation fails. Usage: scripts/faults/run_all.sh [--speed N] [--ci] [CASE...]
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
speed=20
cases=()
while [ $# -gt 0 ]; do
  case "$1" in
    --speed) speed=$2; shift 2;;
    --ci) mapfile -t cases < <(python3 "$here/faults.py" --list-ci); shift;;
    *) cases+=("$1"); shift;;
  esac
done
[ ${#cases[@]} -gt 0 ] || mapfile -t cases < <(python3 "$here/faults.py" --list)
[ -x "$root/target/release/cmt" ] || (cd "$root" && cargo build --release)
fails=0
results=$(mktemp)
for c in "${cases[@]}"; do
  python3 "$here/faults.py" "$c" --speed "$speed" >>"$results" || fails=$((fails+1))
done
python3 - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print('| case | fault | injected (s) | detected after (s) | response | properties kept | rejoined (s) | gaps | result |')
print('|---|---|---|---|---|---|---|---|---|')
for r in rows:
    d = '—' if r['detected_after_s'] is None else f"{r['detected_after_s']:.3f}"
    print(f"| {r['case']} | `{r['fault']}` | {r['injected_t_s']} | {d} | {r['response']} | "
          f"{'yes' if r['properties_ok'] else 'NO'} | {r['rejoined']} | {r['gaps']} | "
          f"{'ok' if r['ok'] else 'FAIL: ' + '; '.join(r['problems'])} |")
PY
rm -f "$results"
echo "$fails case(s) failed"
[ $fails -eq 0 ]
