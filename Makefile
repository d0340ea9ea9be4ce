# From a fresh clone: `make demo` and `make test` each bootstrap .venv first.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Tests isolate DDS: localhost only; conftest.py picks a ROS_DOMAIN_ID per run.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
# Bytecode in .venv/pycache, not beside the sources: the tree stays clean, and each of the many
# Python processes a test run starts (nodes, pbvs commands) loads the modules compiled instead of
# compiling them again (0.1-0.3 s of CPU each). Unexported: a caller's PYTHONDONTWRITEBYTECODE.
unexport PYTHONDONTWRITEBYTECODE
export PYTHONPYCACHEPREFIX := $(abspath $(VENV))/pycache

.PHONY: setup test test-all demo clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg $(wildcard pbvs_ros/nodes/*.py) $(wildcard pbvs_ros/*/*.c)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	@touch $(STAMP)

# Two pytest-xdist workers, one test file at a time each (--dist loadfile): a file's tests keep
# their order and module fixtures, and each worker has a DDS domain of its own (conftest.py).
# Most tests wait on processes and DDS, so two workers on two cores take about 2/3 of one's time.
# PYTEST_WORKERS=0 runs them in this process, one after the other.
PYTEST_WORKERS ?= 2
# Files are handed out in conftest.py's order (the long ones first), not xdist's (most tests first).
PYTEST_PARALLEL := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder)

test: setup
	$(PY) -m pytest -q -m "not slow" $(PYTEST_PARALLEL)

test-all: setup
	$(PY) -m pytest -q $(PYTEST_PARALLEL)

# a DDS domain of the demo's own unless one is set, so two demos on one machine never cross
demo: setup
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$$$ % 200 + 1 ))} $(VENV)/bin/pbvs demo

clean:
	rm -rf $(VENV) build install log .pytest_cache .hypothesis
	find pbvs_ros -name "*.so" -delete

# the sample bag of the replay tests (bags/README.md): the demo's task-function run (theta_x = 15 deg)
# recorded by `pbvs launch --record`, zstd chunks
.PHONY: sample-bag
sample-bag: setup
	rm -rf bags/sample_demo
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$$$ % 200 + 1 ))} $(VENV)/bin/pbvs launch --law task_function --theta-x 15 \
		--record bags/sample_demo --record-compression zstd

# config/pbvs.yaml from every node's declared parameters (PARAMS); test_params.py checks they agree
.PHONY: params-file
params-file: setup
	$(VENV)/bin/pbvs param defaults -o config/pbvs.yaml
