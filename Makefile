# facelab: `make demo` builds the demo lab and opens the GUI on it; `make test` runs the tests;
# `make bench` runs the benchmarks. Each sets everything up on a fresh Debian/Ubuntu machine.
SHELL  := /bin/bash
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.facelab-installed
STUDY  ?= demo-study
DEMO_ARGS ?=

.PHONY: setup sysdeps demo test lint bench bench-studies clean fuzz

setup: sysdeps $(STAMP)

sysdeps:
	@bash tools/sysdeps.sh

$(STAMP): pyproject.toml constraints.txt
	@echo "Setting up $(VENV): facelab and the Python packages pinned in constraints.txt (2-3 minutes on a fresh machine)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	set -o pipefail; $(BIN)/python -m pip install --progress-bar off -c constraints.txt -e '.[test]' \
	  | awk '/^(Collecting|Successfully)/ { print; fflush() }'
	@touch $(STAMP)

demo: setup
	$(BIN)/facelab demo --out $(STUDY) --force $(DEMO_ARGS)
	@if [ -n "$$DISPLAY" ] || [ -n "$$WAYLAND_DISPLAY" ]; then \
	  $(BIN)/facelab gui $(STUDY); \
	else \
	  echo "No display: the GUI was not opened. Open it later with: $(BIN)/facelab gui $(STUDY)"; \
	fi

# lint: ruff (rules in pyproject.toml), mypy on pipeline/, the import contracts
lint: setup
	$(BIN)/ruff check pipeline app widgets tests tools benchmarks resources
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

test: lint
	$(BIN)/python -m pytest -p no:cacheprovider $(PYTEST_ARGS)

# fuzz: every reader of pipeline/formats on 2000 mutated files each, in child processes (a crash
# or a hang fails the test); `make test` runs the same tests on a few dozen inputs per reader.
fuzz: setup
	FACELAB_FUZZ_EXAMPLES=2000 $(BIN)/python -m pytest -p no:cacheprovider tests/test_fuzz_readers.py $(PYTEST_ARGS)

bench: setup
	$(BIN)/python -m benchmarks $(BENCH_ARGS)

# The demo studies the codebook, evaluation, live and GUI-latency benchmarks measure on
# (about 15 and 35 minutes on a 2-core machine); without them those benchmarks use small ones.
bench-studies: setup
	test -f .bench/demo60/study.toml || $(BIN)/facelab demo --out .bench/demo60 --utterances 60 --voices 3 --seed 8
	test -f .bench/paper200/study.toml || $(BIN)/facelab demo --out .bench/paper200 --utterances 200 --voices 3 --seed 8

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
