# zsg-serve: `make run` serves the bundled default model; `make test` runs every test.
# Heavy Python environments live outside the clone, keyed by their lock file's hash, so every
# fresh clone reuses them.

SHELL := /bin/bash
CACHE ?= $(HOME)/.cache/zsg-serve
PYTHON ?= python3
TEST_LOCK := tools/requirements-test.txt
TEST_VENV := $(CACHE)/venv-test-$(shell sha256sum $(TEST_LOCK) | cut -c1-16)
BIN := target/release/zsg

.PHONY: run test build venv-test bench

build:
	cargo build --release --locked

$(TEST_VENV)/.ok: $(TEST_LOCK)
	@mkdir -p $(CACHE)
	$(PYTHON) -m venv $(TEST_VENV)
	$(TEST_VENV)/bin/pip install --quiet --disable-pip-version-check -r $(TEST_LOCK)
	touch $@

venv-test: $(TEST_VENV)/.ok

test: build venv-test
	cargo test --release --locked
	$(TEST_VENV)/bin/python -m pytest -q tests/python

bench: build
	cargo bench --locked
