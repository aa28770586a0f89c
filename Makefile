# The README's two commands: `make demo` and `make test`. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test setup lint paper clean

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,plot]'
	# MAVProxy for the end-to-end tests, headless: its GUI dependencies are not needed.
	$(BIN)/python -m pip install --quiet --no-deps 'MAVProxy>=1.8.70'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/attctl demo

paper: $(STAMP)
	$(BIN)/attctl paper

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) paper-out demo-out .pytest_cache .ruff_cache
