#!/usr/bin/env bash
# Fault case overrun_detect (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" overrun_detect "$@"
