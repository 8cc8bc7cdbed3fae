# twin-cosim: one virtual environment, installed only from constraints.txt.
#   make run    set up, build the FMU, run the paper's hexagon task on it
#   make test   set up, build the FMU, run the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= runs/hexagon

.PHONY: setup fmu run test lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip==26.3"
	@# ~3.5 GB in the venv, no wheel cache beside it; a full disk failed CI's install once.
	$(BIN)/python -m pip install --quiet --no-cache-dir -c constraints.txt -e ".[test]" \
		|| { echo "make setup: pip failed; free space (the venv needs ~3.5 GB):" >&2; \
		     df -h . "$${TMPDIR:-/tmp}" >&2; exit 1; }
	$(BIN)/python -m pip check
	touch $@

fmu: setup
	@if $(BIN)/python -c "import twin_cosim.twin.fmu_build" 2>/dev/null; then \
		$(BIN)/twin-cosim fmu build --output fmus/ur10e.fmu; fi

run: setup fmu
	$(BIN)/twin-cosim run $(if $(wildcard fmus/ur10e.fmu),--plant fmus/ur10e.fmu,) --out $(OUT) --overwrite

# Both cores (pytest-xdist); the tests that bind the robot's ports share one worker.
TEST_WORKERS ?= 2
test: setup fmu
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: setup fmu
	$(BIN)/python bench/bench_mpc.py

clean:
	rm -rf $(VENV) fmus/ur10e.fmu fmus/build runs
