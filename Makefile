# Quick start: `make demo` and `make test` (each creates .venv when missing).
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip

.PHONY: demo test install install-dev bench clean

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e .
	@touch $@

$(VENV)/.installed-dev: $(VENV)/.installed
	$(PIP) install -q -e '.[dev]'
	@touch $@

install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

demo: $(VENV)/.installed
	$(PY) -m experiments.demo

test: $(VENV)/.installed-dev
	$(PY) -m pytest -q

# Benchmarks (not part of the tests); JaxMARL is installed without touching jax/flax.
bench: $(VENV)/.installed-dev
	$(PIP) install -q --no-deps jaxmarl==0.2.0 jaxtyping wadler-lindig matplotlib pyparsing cycler python-dateutil kiwisolver fonttools
	$(PY) benchmarks/overcooked_throughput.py

clean:
	rm -rf $(VENV) outputs .pytest_cache
