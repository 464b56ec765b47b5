#!/usr/bin/env bash
# Install what the tests need into ./.venv and run every test tier.
#   bash tools/test.sh            # all tiers
#   bash tools/test.sh -k sil     # extra arguments go to pytest
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# System tools of the multi-process tier (private network namespace): unshare, ip.
if [ "$(id -u)" = 0 ] && ! command -v ip >/dev/null 2>&1; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2) \
    || echo "warning: could not install iproute2; the multi-process tier will skip" >&2
fi

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q -e '.[test]'

# Host tiers: unit, SIL, multi-process (udp_multicast inside a private netns).
.venv/bin/python -m pytest "$@"
