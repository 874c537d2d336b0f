#!/usr/bin/env bash
# The test command of the README (make test), after scripts/setup_env.sh: the unit tests first
# (no DDS: the cores, the model, the tools) on two pytest-xdist workers, then the graph tests
# (real nodes on DDS, loopback) on three: a graph test mostly waits (on node processes starting
# and stopping, on DDS discovery, on real time), so that two of them kept a 2-core host's cores
# under half busy. Every worker has a range of ROS domain ids of its own (test/conftest.py).
# HVTS_TEST_WORKERS: the workers of both runs. Extra arguments go to both runs (e.g. a test
# file, -k name); a run that selects no test is no failure.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
rc=0
for marker in unit 'not unit'; do
  if [ "$marker" = unit ]; then workers=${HVTS_TEST_WORKERS:-2}; else workers=${HVTS_TEST_WORKERS:-3}; fi
  echo "[test] -m '$marker'"
  "$PY" -m pytest -q -n "$workers" -m "$marker" "$@"
  code=$?
  if [ "$code" -ne 0 ] && [ "$code" -ne 5 ]; then rc=$code; fi
done
exit $rc
