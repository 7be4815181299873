# Two commands set up everything on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: demo test test-slow bench clean-venv

$(BIN)/haco-bench: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[dev]'
	touch $(BIN)/haco-bench

demo: $(BIN)/haco-bench
	$(BIN)/haco-bench demo --out demo_out

test: $(BIN)/haco-bench
	$(BIN)/python -m pytest -q

test-slow: $(BIN)/haco-bench
	$(BIN)/python -m pytest -q -m slow

bench: $(BIN)/haco-bench
	$(BIN)/python benchmarks/step_rate.py

clean-venv:
	rm -rf $(VENV)
