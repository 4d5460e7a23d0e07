# The project's commands. `make test` is what CI runs (through .ci/run).
PY ?= python

.PHONY: test lint typecheck unit evaluate bench

test: lint typecheck unit

lint:
	ruff check model tests

typecheck:
	mypy

unit:
	$(PY) -m pytest

evaluate:
	sattn evaluate --fold all --protocol sgan --samples 20 --json results/sgan.json
	sattn evaluate --fold all --protocol paper --samples 20 --json results/paper.json

bench:
	sattn bench model
