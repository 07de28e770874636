# The two commands a new user needs: `make demo` and `make test`. Both set up first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.volt3d-installed
TORCH := torch==2.13.0
DEMO_DIR ?= runs/demo

.PHONY: setup test demo lint paper clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[dev,app]"
	touch $(STAMP)

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest tests

demo: setup
	$(PY) -m volt3d.cli demo --out $(DEMO_DIR)

# The paper reproduction on the procedural benchmark (resumable; finished runs are skipped).
paper: setup
	$(PY) -m volt3d.cli paper --out runs/paper --results results/paper

lint: setup
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .ruff_cache
