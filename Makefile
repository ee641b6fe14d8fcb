# The README's two commands live here. Both build .venv/ by themselves on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)
DEMO_DIR ?= out/demo

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

# The paper's three protocols on the simulated bench at full speed; prints the report's path.
demo: $(STAMP)
	@rm -rf $(DEMO_DIR)
	$(BIN)/cdpr-bench run protocols/free.toml protocols/tmd.toml protocols/etmd.toml \
		--simulated-hardware --speed max --out $(DEMO_DIR)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulation.py
	$(BIN)/python benchmarks/bench_settling_grid.py
	$(BIN)/python benchmarks/bench_recording.py
	$(BIN)/python benchmarks/bench_identification.py
	$(BIN)/python benchmarks/bench_gui.py
	$(BIN)/python benchmarks/bench_sweep.py
	$(BIN)/python benchmarks/bench_startup.py
	$(BIN)/python benchmarks/bench_damaged_files.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
