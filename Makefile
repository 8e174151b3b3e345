# The two set-up commands: `make compare` (the main job) and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: compare test bench peers lint docs install clean wheel-check

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

compare: $(STAMP)
	$(BIN)/python experiments/compare.py $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check apexdp_opt formulations experiments tests
	$(BIN)/mypy apexdp_opt experiments  # formulations/ as apexdp_opt.formulations (the symlink)

DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

# The documentation site (docs/ + the API reference from the docstrings) into site/; strict: a
# broken link or reference fails the build
docs: $(DOCS_STAMP)
	$(BIN)/mkdocs build --strict --quiet

# The wheel as a user without -e gets it: built, installed with no deps into an empty folder, and
# run from outside the repo (the built-in assets must come from the wheel's package data)
WHEEL_DIR := build/wheel-check
wheel-check: $(STAMP)
	rm -rf $(WHEEL_DIR) && mkdir -p $(WHEEL_DIR)
	$(BIN)/python -m pip wheel --quiet --no-deps --wheel-dir $(WHEEL_DIR)/dist .
	$(BIN)/python -m pip install --quiet --no-deps --target $(WHEEL_DIR)/site $(WHEEL_DIR)/dist/*.whl
	cd $(WHEEL_DIR) && PYTHONPATH=site $(abspath $(BIN))/python -c "import apexdp_opt; print(apexdp_opt.__file__)" \
	  | grep -q "$(WHEEL_DIR)/site/apexdp_opt/"
	cd $(WHEEL_DIR) && PYTHONPATH=site site/bin/apexdp cars
	cd $(WHEEL_DIR) && PYTHONPATH=site site/bin/apexdp safe-speed --track Cherry --car Porsche

bench: $(STAMP)
	$(BIN)/python experiments/bench.py $(ARGS)

# Peers for `make bench ARGS="--groups dp,peers"`: TUMFTM trajectory_planning_helpers (its quadprog
# 0.1.7 pin does not build on Python 3.11, so without deps, with quadprog 0.1.14) and toppra.
peers: $(STAMP)
	$(BIN)/python -m pip install --quiet --no-deps trajectory-planning-helpers==0.79
	$(BIN)/python -m pip install --quiet quadprog==0.1.14 "toppra>=0.6.3"

clean:
	rm -rf $(VENV) results build site *.egg-info
