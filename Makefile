# binpick: two commands set everything up on a fresh machine.
#   make demo   - create .venv, install binpick, run the demo on the embedded simulated cell
#   make test   - the same set-up, then ruff, mypy and the test suite (2 xdist workers; it runs
#                 every benchmark's --smoke form too: tests/test_benchmarks.py)
#   make bench  - every benchmark's --quick form (make bench SIZE=smoke: the tiny form)
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.binpick-installed
# Shared libraries that the wheels need at run time: Open3D (libusb), MuJoCo's EGL renderer (Mesa).
DEBS   := libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1
# For the tests only: the operator page's headless-browser test (tests/serve/test_page.py; skipped
# without it).
TEST_DEBS := chromium
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test lint bench debs venv clean

demo: $(STAMP)
	$(BIN)/binpick demo

test: $(STAMP)
	@$(MAKE) --no-print-directory debs DEBS="$(TEST_DEBS)"
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy
	$(BIN)/python -m pytest -n auto --maxprocesses 2 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy

# every benchmark's --quick form (minutes); SIZE=smoke for the tiny form that make test runs too
SIZE ?= quick
bench: $(STAMP)
	@for b in benchmarks/[!_]*.py; do echo "== $$b"; $(BIN)/python $$b --$(SIZE) || exit 1; done

venv: $(STAMP)

debs:
	@missing=""; for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = "0" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	else \
	  echo "warning: missing Debian packages:$$missing (run 'sudo apt-get install$$missing')"; \
	fi

$(STAMP): pyproject.toml | debs
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; binpick needs Python 3.11"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $(STAMP)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
