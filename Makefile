# The two commands a new user needs: `make demo` and `make test`. Both set up first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.volt3d-installed
TORCH := torch==2.13.0
# Where pip finds torch: empty for pip's default index; on a machine without a GPU set it to PyTorch's own
# index of CPU wheels (README, "Install"), or the default index gives the multi-GB CUDA build.
TORCH_INDEX ?=
TORCH_FROM := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX),)
DEMO_DIR ?= runs/demo

# Extra arguments of `volt3d demo` (e.g. DEMO_ARGS="--per-category 4 --steps 1": what the README test uses).
DEMO_ARGS ?=
# `make test-min`: the suite against the minimum versions pyproject.toml declares (own venv; torch stays
# at $(TORCH)). A separate job, not part of `make test`: it installs an older copy of every dependency.
MIN_VENV := .venv-min

.PHONY: setup test test-min demo lint paper clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH) $(TORCH_FROM)
	$(PY) -m pip install -q -e ".[dev,app]"
	touch $(STAMP)

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest tests

test-min:
	$(PYTHON) -m venv $(MIN_VENV)
	$(MIN_VENV)/bin/python -m pip install -q --upgrade pip
	$(MIN_VENV)/bin/python -m pip install -q $(TORCH) $(TORCH_FROM)
	$(PYTHON) .ci/min_constraints.py $(TORCH) > $(MIN_VENV)/constraints.txt
	$(MIN_VENV)/bin/python -m pip install -q -c $(MIN_VENV)/constraints.txt -e ".[dev,app]"
	$(MIN_VENV)/bin/python -m pytest tests

demo: setup
	$(PY) -m volt3d.cli demo --out $(DEMO_DIR) $(DEMO_ARGS)

# The paper reproduction on the procedural benchmark (resumable over sessions: finished runs are skipped,
# an interrupted one resumes; about 6 h on two cores, docs/paper-results.md).
paper: setup
	$(PY) -m volt3d.cli paper --out runs/paper --results results/paper

lint: setup
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) $(MIN_VENV) build dist src/*.egg-info .pytest_cache .ruff_cache
