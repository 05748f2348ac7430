#!/usr/bin/env bash
# Fault case delay_acm (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" delay_acm "$@"
