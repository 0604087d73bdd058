# Two commands do all of the set-up on a fresh machine:
#   make demo   - the main job on the embedded default (writes to out/demo and prints what it wrote)
#   make test   - the whole test suite
# Both create .venv on first use and install only what is missing: torch 2.13.0 first (so this machine's CPU wheel
# is used and the project's torch range pulls nothing bigger), then the project with its test extras.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.echoarena-installed
export MUJOCO_GL ?= egl

.PHONY: demo test lint setup clean-venv

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install --disable-pip-version-check -q torch==2.13.0
	$(PY) -m pip install --disable-pip-version-check -q -e '.[test]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(PY) -m echoarena demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean-venv:
	rm -rf $(VENV)
