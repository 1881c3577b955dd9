# Each target creates .venv when it is missing and installs hipjax into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench notebooks notebooks-run clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/hipjax reproduce --out reproduce_out

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

# JupyterLab with the explorer's widgets, opened on notebooks/.
notebooks: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[dev,notebooks]'
	$(BIN)/jupyter lab notebooks/

# Executed copies (with their figures) for reading without a kernel.
notebooks-run: $(STAMP)
	$(BIN)/python notebooks/execute.py --output out/notebooks

clean:
	rm -rf $(VENV) reproduce_out
