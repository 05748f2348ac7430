#!/usr/bin/env bash
# Fault case ground_11th (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" ground_11th "$@"
