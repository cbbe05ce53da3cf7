# Two commands on a fresh clone: `make test` and `make reproduce-figures`.
# Both bootstrap: a virtual environment, `pip install -e .[dev]`, glslang-tools and Debian's
# chromium from apt when missing and apt is usable (the browser tests, and the reference
# run's browser part, drive it through Playwright from pip, which downloads no browser).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PROFILE ?= default

CHROMIUM ?= /usr/bin/chromium

.PHONY: setup chromium test soak bench reproduce-figures quick-figures peers device-pack gpu-targets lint clean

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

# The browser tests are skipped, saying why, where chromium cannot be had.
chromium:
	@test -x $(CHROMIUM) || { \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium \
	      fonts-liberation) >/dev/null 2>&1 \
	      || echo "note: could not install chromium; the browser tests will be skipped"; \
	  else echo "note: $(CHROMIUM) missing and apt unusable; the browser tests will be skipped"; fi; }

test: setup chromium
	$(BIN)/python -m pytest -q

# The long runs of the shipped scenes at full size, beyond make test's ten minutes.
soak: setup
	$(BIN)/python -m pytest -q -m soak

bench: setup
	$(BIN)/python -m pytest tests/benchmarks --benchmark-only --benchmark-json=reports/data/benchmarks.json

reproduce-figures: setup chromium
	$(BIN)/fluidbench reproduce --profile $(PROFILE)

quick-figures: setup
	$(BIN)/fluidbench reproduce --profile quick --out out/quick

# The peers experiment against SPlisHSPlasH, Taichi, VTK, scikit-image, PyMCubes, NumPy/scipy.
peers: setup
	$(BIN)/python -m pip install --quiet -e '.[peers]'
	$(BIN)/fluidbench run peers --profile $(PROFILE)
	$(BIN)/fluidbench report

# The GPU performance targets in one short run on an NVIDIA machine that has Python, numpy, pandas
# and matplotlib but no package registry (a lent device).  Here, `make device-pack` puts what
# it lacks beside the checkout: the moderngl and glcontext wheels in .whl/, the GL loaders'
# debs in .gl/ (both ignored by git; carry them; the debs are unpacked into / only where no
# libEGL is installed).  There, `make gpu-targets GPU_OUT=DIR`
# measures the best and the report's 64K and 1M steps (peers step) and the 64K and 1M
# frames (frame), full profile, and writes DIR/data/*.csv, DIR/REPORT.md and the device.
GPU_PYTHON ?= python3
GPU_OUT    ?= out/gpu
GPU_STEP_N ?= 65536,1000000
GPU_FRAME_N ?= 65536,1048576
WHEELS     := moderngl==5.13.0 glcontext==3.1.0
LOADERS    := libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2
APT_AMD64  := -oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64
NVIDIA_EGL := /usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json

device-pack: setup
	mkdir -p .whl .gl /tmp/amd64/partial
	$(BIN)/python -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 \
	  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
	  --platform manylinux2014_x86_64 -d .whl $(WHEELS)
	apt-get $(APT_AMD64) update -qq && cd .gl && apt-get $(APT_AMD64) download $(LOADERS)

gpu-targets:
	mkdir -p $(GPU_OUT)
	set -e; \
	if ! ldconfig -p | grep -q 'libEGL.so.1 ' && ls .gl/*.deb >/dev/null 2>&1; then \
	  for f in .gl/*.deb; do dpkg -x $$f /; done; ldconfig; fi; \
	if ls .whl/*.whl >/dev/null 2>&1; then \
	  $(GPU_PYTHON) -m pip install -q --no-index --no-deps --no-compile --no-cache-dir \
	    --upgrade --target /tmp/site .whl/*.whl; fi; \
	export PYTHONPATH=$(CURDIR):/tmp/site PYTHONUNBUFFERED=1; \
	if [ -e $(NVIDIA_EGL) ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$(NVIDIA_EGL); fi; \
	fb="$(GPU_PYTHON) -m fluidbench"; \
	$$fb device --json > $(GPU_OUT)/device.json; \
	$$fb run peers --profile full --variants fluidbench-best,fluidbench-report \
	  --set N=$(GPU_STEP_N) --out $(GPU_OUT); \
	$$fb run frame --profile full --set N=$(GPU_FRAME_N) --set S=64 --out $(GPU_OUT); \
	$$fb report $(GPU_OUT)/data/*.csv --out $(GPU_OUT)

lint: setup
	$(BIN)/ruff check fluidbench tests experiments

clean:
	rm -rf $(VENV) .pytest_cache .benchmarks out .whl .gl
