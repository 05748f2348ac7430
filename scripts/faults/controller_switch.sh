#!/usr/bin/env bash
# Fault case controller_switch (see faults.py and docs/FAULTS.md).
exec python3 "$(dirname "$0")/faults.py" controller_switch "$@"
