#!/usr/bin/env bash
# The test command of the README (make test), after scripts/setup_env.sh: the unit tests first
# (no DDS: the cores, the model, the tools), then the graph tests (real nodes on DDS, loopback),
# each on two pytest-xdist workers; every worker has a range of ROS domain ids of its own
# (test/conftest.py). Extra arguments go to both runs (e.g. a test file, -k name); a run that
# selects no test is no failure.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
WORKERS=${HVTS_TEST_WORKERS:-2}
rc=0
for marker in unit 'not unit'; do
  echo "[test] -m '$marker'"
  "$PY" -m pytest -q -n "$WORKERS" -m "$marker" "$@"
  code=$?
  if [ "$code" -ne 0 ] && [ "$code" -ne 5 ]; then rc=$code; fi
done
exit $rc
