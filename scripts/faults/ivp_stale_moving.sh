#!/usr/bin/env bash
# Fault case ivp_stale_moving (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" ivp_stale_moving "$@"
