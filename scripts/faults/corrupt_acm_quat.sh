#!/usr/bin/env bash
# Fault case corrupt_acm_quat (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" corrupt_acm_quat "$@"
