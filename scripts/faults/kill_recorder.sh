#!/usr/bin/env bash
# Fault case kill_recorder (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" kill_recorder "$@"
