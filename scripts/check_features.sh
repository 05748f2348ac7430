#!/usr/bin/env bash
# Do `cargo build --release` (the cmt package) and `cargo test --workspace --release` build the crates
# they share with the same features? When a dev-dependency turns on a feature of a shared crate, the
# test build compiles that crate and everything above it (iceoryx2, the cmt library, ...) a second
# time. Prints the crates whose features differ and exits 1 if there are any; the fix is to ask for the
# feature in the root package's [dependencies] (see the zerocopy entry in Cargo.toml).
set -euo pipefail
cd "$(dirname "$0")/.."
fmt='{p}|{f}'
build=$(cargo tree -p cmt -e normal --prefix none -f "$fmt")
tests=$(cargo tree --workspace -e normal,dev --prefix none -f "$fmt")
python3 - "$build" "$tests" <<'PY'
import sys
def features(text):
    d = {}
    for line in text.splitlines():
        if '|' not in line:
            continue
        pkg, f = line.replace(' (*)', '').split('|', 1)
        d.setdefault(' '.join(pkg.split()[:2]), set()).add(f.strip())
    return d
build, tests = features(sys.argv[1]), features(sys.argv[2])
bad = [(p, f, tests.get(p)) for p, f in sorted(build.items()) if tests.get(p) != f]
for p, f, g in bad:
    print(f"{p}: features {sorted(f)} in the release build, {sorted(g or [])} in the test build")
print(f"{len(bad)} shared crates built with other features by the tests")
sys.exit(1 if bad else 0)
PY
