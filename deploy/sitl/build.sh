#!/usr/bin/env bash
# Build ArduPilot Rover SITL (board "sitl") from a GIVEN checkout. Fetches nothing itself.
#
#   deploy/sitl/build.sh /path/to/ardupilot [/path/to/build-venv]
#
# The checkout must already contain these submodules (at the commits the superproject pins,
# `git ls-tree HEAD modules/...`, where those exist; lwip's master works otherwise):
#   modules/waf
#   modules/mavlink            (with its nested modules/mavlink/pymavlink)
#   modules/littlefs           (ArduPilot/littlefs)
#   modules/lwip               (headers only)
#   modules/DroneCAN/libcanard modules/DroneCAN/DSDL
#   modules/DroneCAN/dronecan_dsdlc modules/DroneCAN/pydronecan
# A snapshot may lack a few large files (CMSIS .a, board images): none is needed for SITL.
# Needs g++ and make. The build venv (created if missing, default <checkout>/../venv) gets
# empy==3.3.4 pexpect future lxml pymavlink dronecan from the configured package index.
# About 12 min on 2 idle cores, ~300 MB RAM, 1.1 GB on disk. Prints the binary path on success:
#   <checkout>/build/sitl/bin/ardurover
# Environment: JOBS (default 2); OPT, e.g. OPT=-O0: the C++ optimisation level in place of
# ArduPilot's -O3 for SITL (written into the configured build cache, the source is untouched):
# a 2-3x faster compile on a loaded machine, a slower but still real-time rover at speedup 1.
set -euo pipefail

if [ $# -lt 1 ] || [ ! -f "$1/wscript" ]; then
    echo "usage: $0 ARDUPILOT_CHECKOUT [BUILD_VENV] (no wscript in '${1:-}')" >&2
    exit 2
fi
src=$(cd "$1" && pwd)
venv=${2:-$(dirname "$src")/venv}
jobs=${JOBS:-2}

missing=0
for m in waf mavlink mavlink/pymavlink littlefs lwip DroneCAN/libcanard DroneCAN/DSDL \
         DroneCAN/dronecan_dsdlc DroneCAN/pydronecan; do
    if [ -z "$(ls -A "$src/modules/$m" 2>/dev/null)" ]; then
        echo "missing submodule: $src/modules/$m (check it out first; this script fetches nothing)" >&2
        missing=1
    fi
done
[ "$missing" = 0 ] || exit 2

if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q 'empy==3.3.4' pexpect future lxml pymavlink dronecan
fi

cd "$src"
"$venv/bin/python" ./waf configure --board sitl --no-submodule-update
if [ -n "${OPT:-}" ]; then
    case "$OPT" in -O0|-O1|-O2|-O3|-Os|-Og) ;; *) echo "OPT must be one of -O0 -O1 -O2 -O3 -Os -Og, got '$OPT'" >&2; exit 2;; esac
    sed -i "s/'-O3'/'$OPT'/g" build/c4che/sitl_cache.py
fi
"$venv/bin/python" ./waf rover -j"$jobs"
bin="$src/build/sitl/bin/ardurover"
test -x "$bin"
echo "$bin"
