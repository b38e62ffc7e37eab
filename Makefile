# destine: the two commands a fresh machine needs are `make run` and `make test`.
# Both install what is missing (idempotently) first.

VENV   ?= .venv
PYTHON ?= python3
STAMP  := $(VENV)/.installed
CARGO  ?= cargo

.PHONY: setup build run test bench clean-venv

# SUMO 1.28.0 (official eclipse-sumo wheel), traci, sumolib into a project-local venv.
setup: $(STAMP)

$(STAMP): requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --disable-pip-version-check -q -r requirements.txt
	$(VENV)/bin/python -c "import sumolib, traci, sys; print('python side ready:', sys.version.split()[0])"
	touch $@

build: setup
	$(CARGO) build --workspace

# The main job.
run: build
	mkdir -p recordings
	$(CARGO) run -- trace scenarios/grid4/scenario.toml --steps 600 --out recordings/grid4_trace.csv

# Every test of the workspace, against a real sumo.
test: setup
	$(CARGO) test --workspace

bench: setup
	$(CARGO) run --release -- bench sumo scenarios/grid4/scenario.toml

clean-venv:
	rm -rf $(VENV)
