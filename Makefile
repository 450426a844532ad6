# Two commands (README): `make demo` runs the paper's scenario end to end, `make test` the tests.
# Both create the project-local virtual environment .venv when it is missing or out of date.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# DDS discovery stays on this machine, on a random domain, for every command here.
ROS_ENV = ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$(od -An -N2 -tu2 /dev/urandom) % 100 + 1 ))}

.PHONY: setup demo test bench soak

setup: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt -r requirements-dev.txt
	touch $(STAMP)

# The report's runs in worker processes, one per core (each on a ROS_DOMAIN_ID of its own).
JOBS ?= $(shell nproc 2>/dev/null || echo 2)

demo: $(STAMP)
	$(ROS_ENV) PYTHONPATH=$(CURDIR) $(PY) -m lhd_smpc.tools.report --output output/paper_circle \
		--jobs $(JOBS)
	$(ROS_ENV) PYTHONPATH=$(CURDIR) $(PY) -m lhd_smpc.tools.report --config config/figure_eight.yaml \
		--output output/figure_eight --jobs $(JOBS)
	$(ROS_ENV) PYTHONPATH=$(CURDIR) $(PY) -m lhd_smpc.tools.report --config config/lhd_cycle.yaml \
		--output output/lhd_cycle --jobs $(JOBS)

# The tests run in parallel (pytest-xdist), one worker per core unless PYTEST_WORKERS says how
# many (PYTEST_WORKERS=0: one process); test/conftest.py puts each worker on a DDS domain of its
# own, and --dist loadfile keeps the tests of one file in one worker (module fixtures shared).
PYTEST_WORKERS ?= auto
test: $(STAMP)
	$(ROS_ENV) PYTHONPATH=$(CURDIR) $(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile test

bench: $(STAMP)
	$(ROS_ENV) PYTHONPATH=$(CURDIR) $(PY) -m lhd_smpc.tools.benchmarks

soak: $(STAMP)
	$(ROS_ENV) PYTHONPATH=$(CURDIR) $(PY) -m lhd_smpc.tools.soak --hours 1.0
