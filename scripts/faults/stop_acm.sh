#!/usr/bin/env bash
# Fault case stop_acm (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" stop_acm "$@"
