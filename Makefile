# Two commands on a fresh clone: `make test` and `make reproduce-figures`.
# Both bootstrap: a virtual environment, `pip install -e .[dev]`, and glslang-tools from apt
# when glslangValidator is missing and apt is usable.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PROFILE ?= default

.PHONY: setup test bench reproduce-figures quick-figures peers lint clean

setup: $(STAMP) glslang

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Shader validation against the ES profile is skipped by the tests when this is not possible.
glslang:
	@command -v glslangValidator >/dev/null 2>&1 || { \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && apt-get install -y -qq glslang-tools) >/dev/null 2>&1 \
	      || echo "note: could not install glslang-tools; ES validation tests will be skipped"; \
	  else echo "note: glslangValidator missing and apt unusable; ES validation tests skipped"; fi; }

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python -m pytest tests/benchmarks --benchmark-only --benchmark-json=reports/data/benchmarks.json

reproduce-figures: setup
	$(BIN)/fluidbench reproduce --profile $(PROFILE)

quick-figures: setup
	$(BIN)/fluidbench reproduce --profile quick --out out/quick

# The peers experiment against SPlisHSPlasH, Taichi, VTK, scikit-image, PyMCubes, NumPy/scipy.
peers: setup
	$(BIN)/python -m pip install --quiet -e '.[peers]'
	$(BIN)/fluidbench run peers --profile $(PROFILE)
	$(BIN)/fluidbench report

lint: setup
	$(BIN)/ruff check fluidbench tests experiments

clean:
	rm -rf $(VENV) .pytest_cache .benchmarks out
