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

# The main job: the smoke suite closed-loop with the best predictor the
# project has, recordings and summaries into recordings/.
MAIN_PREDICTOR ?= physics6
run: build
	$(CARGO) run -- suite scenarios/suites/smoke.toml --out recordings --predictor $(MAIN_PREDICTOR)

# Every test of the workspace, against a real sumo.
test: setup
	$(CARGO) test --workspace

bench: setup
	$(CARGO) run -- bench sumo scenarios/grid4/scenario.toml

clean-venv:
	rm -rf $(VENV)
