#!/usr/bin/env bash
# Fault case reorder_ivp (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" reorder_ivp "$@"
