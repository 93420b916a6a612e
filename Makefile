# Two entry points for a fresh machine: `make demo` (the main job on the tiny embedded default) and
# `make test` (the default, fast test suite). Each creates .venv and installs what it needs.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Side interpreter with LeRobot's own dataset code, for tests/test_data_lerobot_compat.py only:
# lerobot-dataset cannot live in .venv (see README, Data). ~1 min and 1.8 GB on this machine.
LEROBOT_VENV := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
# Side interpreter with openpi's own websocket client, for tests/test_serving_openpi.py only:
# openpi-client pins numpy < 2 (not beside LIBERO's numpy 2) and forgets typing_extensions. ~10 s.
OPENPI_VENV := .venv-openpi
OPENPI_STAMP := $(OPENPI_VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export TOKENIZERS_PARALLELISM ?= false

.PHONY: install demo test test-slow lint clean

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

$(LEROBOT_STAMP):
	@test -x $(LEROBOT_VENV)/bin/python || $(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install -q torch==2.13.0 lerobot-dataset==0.4.4
	@touch $(LEROBOT_STAMP)

$(OPENPI_STAMP):
	@test -x $(OPENPI_VENV)/bin/python || $(PYTHON) -m venv $(OPENPI_VENV)
	$(OPENPI_VENV)/bin/python -m pip install -q openpi-client==0.1.2 typing_extensions==4.16.0
	@touch $(OPENPI_STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) scripts/demo.py

# One torch thread: the suite runs small models serially on a 2-core machine, where a second thread
# gains little idle and loses many times over when other work shares the cores.
test: $(STAMP) $(LEROBOT_STAMP) $(OPENPI_STAMP)
	OMP_NUM_THREADS=1 WAM_LEROBOT_PYTHON=$(abspath $(LEROBOT_VENV))/bin/python \
	WAM_OPENPI_PYTHON=$(abspath $(OPENPI_VENV))/bin/python $(PY) -m pytest -q --durations=15

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) $(OPENPI_VENV) .pytest_cache .ruff_cache
