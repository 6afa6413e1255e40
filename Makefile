# Two entry points for a fresh machine with Python 3.11: `make compare` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: install compare test test-slow lint format clean

# torch first, pinned: a bare `torch` requirement would pull a multi-GB CUDA build. The pin is the
# CPU build where pip's index or find-links serves one (the development and CI machines); elsewhere
# add --index-url https://download.pytorch.org/whl/cpu (README, "Install by hand").
$(BIN)/.installed: setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $@

install: $(BIN)/.installed

compare: install
	$(BIN)/python benchmarks/compare.py --methods dpomh,il,hist,minimap

test: install
	$(BIN)/python -m pytest -q

test-slow: install
	$(BIN)/python -m pytest -q -m slow

lint: install
	$(BIN)/ruff check usvhunt_sb3 tests benchmarks
	$(BIN)/ruff format --check usvhunt_sb3 tests benchmarks

format: install
	$(BIN)/ruff format usvhunt_sb3 tests benchmarks
	$(BIN)/ruff check --fix usvhunt_sb3 tests benchmarks

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .ruff_cache
