# The two set-up commands: `make compare` (the main job) and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: compare test bench lint install clean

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
	$(BIN)/mypy apexdp_opt formulations

bench: $(STAMP)
	$(BIN)/python experiments/bench.py $(ARGS)

clean:
	rm -rf $(VENV) results build *.egg-info
