#!/usr/bin/env bash
# Fault case drop_acm (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" drop_acm "$@"
