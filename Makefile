# Quick start: `make demo` and `make test` create .venv from pyproject.toml on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint clean sample-bags

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

# The demo's outputs go to build/demo (replaced on every run: --force is deliberate here).
demo: $(STAMP)
	$(BIN)/qada demo --out build/demo --force

# Regenerate the sample bags shipped in datasets/bags (the demo's inputs).
BAGS := datasets/bags
sample-bags: $(STAMP)
	mkdir -p $(BAGS)
	$(BIN)/qada simulate paper_bench -o $(BAGS)/bench_calibration --seed 1 --force
	$(BIN)/qada simulate paper_office -o $(BAGS)/office_circle --duration-s 20 --power-w 5 \
		--receiver $(BAGS)/bench_calibration.receiver.yaml \
		--true-intrinsics 0.5e-3 -0.3e-3 3.0e-3 --seed 2 --force

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) build *.egg-info
