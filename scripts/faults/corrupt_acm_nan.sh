#!/usr/bin/env bash
# Fault case corrupt_acm_nan (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" corrupt_acm_nan "$@"
