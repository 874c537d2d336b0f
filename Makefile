# The two commands of the README: `make bench` and `make test`.
# Both run scripts/setup_env.sh first (virtualenv, pinned ROS 2 Jazzy wheels,
# hvts_msgs build, hvts_ros install); it is a no-op when nothing changed.
VENV := .venv
PY := $(VENV)/bin/python
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export HVTS_NUMBA_CACHE := $(CURDIR)/$(VENV)/numba-cache

.PHONY: setup bench test benchmarks clean

setup:
	@bash scripts/setup_env.sh

bench: setup
	$(PY) -m hvts_ros.cli bench $(ARGS)

test: setup
	PY=$(PY) bash scripts/run_tests.sh $(ARGS)

benchmarks: setup
	$(PY) benchmarks/bench_rk4.py
	$(PY) benchmarks/bench_nodes.py
	$(PY) benchmarks/bench_budget.py
	$(PY) -m hvts_ros.cli bench --cycles 10 --rpm 3000 --out out/bench3000
	$(PY) -m hvts_ros.cli bench --cycles 10 --rpm 7000 --out out/bench7000

clean:
	rm -rf $(VENV) build out
