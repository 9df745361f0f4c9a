# TorqueLab: `make serve` and `make test` are all a new machine needs.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
HOST    ?= 127.0.0.1
PORT    ?= 8080

.PHONY: serve test lint venv bench repro image-check clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

serve: $(STAMP)
	$(BIN)/torquelab serve --host $(HOST) --port $(PORT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/mintime.py
	$(BIN)/python benchmarks/allocation.py
	$(BIN)/python benchmarks/dashboard.py

# Regenerate the documents written from fresh runs (docs/*.md and docs/figures/).
repro: $(STAMP)
	$(BIN)/python docs/reproduce.py
	$(BIN)/python docs/allocation.py
	$(BIN)/python docs/faultcost.py
	$(BIN)/python docs/closedloop.py
	$(BIN)/python docs/energy.py

image-check: $(STAMP)
	bash .ci/image-check

clean:
	rm -rf $(VENV) build *.egg-info
