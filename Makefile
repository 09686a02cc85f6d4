# QuadWBG-MS. A newcomer needs two commands: `make demo` and `make test`; both run `make setup`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
INSTALLED := $(VENV)/.installed
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: setup system assets demo test test-slow bench lint clean

setup: system $(INSTALLED) assets

system:
	bash scripts/setup_system.sh

$(INSTALLED): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -e ".[dev,ray]"
	touch $(INSTALLED)

assets: $(INSTALLED)
	$(PY) -m quadwbg_ms.cli build-assets

demo: setup
	$(PY) -m quadwbg_ms.cli demo --out out/demo

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) -m quadwbg_ms.cli bench --out out/bench

lint: $(INSTALLED)
	$(VENV)/bin/ruff check quadwbg_ms tasks perception eval tests

clean:
	rm -rf out assets/robots assets/objects assets/cache
