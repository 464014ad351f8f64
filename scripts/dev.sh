#!/usr/bin/env bash
# One entry point for a fresh machine: creates .venv, installs the pinned project, then
#   scripts/dev.sh run [SCENARIO] [launcher options]   -> runs a scenario end to end, bag in bags/
#   scripts/dev.sh test [pytest options]               -> ruff + mypy (all of src) + the whole test suite
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
venv="$here/.venv"
stamp="$venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
if [ ! -f "$stamp" ]; then
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q -e ".[dev]"
  rm -f "$venv"/.installed-*
  touch "$stamp"
fi
export PATH="$venv/bin:$PATH"
export AMENT_PREFIX_PATH="$venv"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
# DDS listens on loopback and shared memory only (Fast DDS profile of msv_ros.dds); MSV_DDS_NETWORK=1 in the
# environment opens the graph to the network for a multi-host run
eval "$(python -c 'import msv_ros.dds as d; d.main()')"
cmd="${1:-run}"; shift || true
case "$cmd" in
  run)
    scenario="${1:-dp_lumped}"; shift || true
    exec msv-launch "$scenario" "$@"
    ;;
  test)
    ruff check src test scripts
    mypy src
    exec python -m pytest "$@"
    ;;
  *)
    echo "usage: scripts/dev.sh run [scenario] [options] | scripts/dev.sh test [pytest options]" >&2
    exit 2
    ;;
esac
