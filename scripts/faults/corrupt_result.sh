#!/usr/bin/env bash
# Fault case corrupt_result (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" corrupt_result "$@"
