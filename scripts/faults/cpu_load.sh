#!/usr/bin/env bash
# Fault case cpu_load (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" cpu_load "$@"
