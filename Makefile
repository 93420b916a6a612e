# Two entry points for a fresh machine: `make demo` (the main job on the tiny embedded default) and
# `make test` (the default, fast test suite). Each creates .venv and installs what it needs.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export TOKENIZERS_PARALLELISM ?= false

.PHONY: install demo test test-slow lint bench clean

$(STAMP): pyproject.toml
	@bash scripts/install_system_deps.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: this machine's local CPU build (an unpinned torch pulls CUDA).
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	@# robosuite wants a private macro file; creating it once silences its warning.
	@$(PY) -c "import os, shutil, robosuite; d = os.path.dirname(robosuite.__file__); \
	  src, dst = os.path.join(d, 'macros.py'), os.path.join(d, 'macros_private.py'); \
	  os.path.exists(dst) or shutil.copyfile(src, dst)" 2>/dev/null
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) scripts/demo.py

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
