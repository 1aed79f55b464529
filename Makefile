# The two commands of the README: `make run` and `make test`. Both set up .venv when needed.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint format setup clean train-default

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh $(VENV)
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(VENV)/bin/poleimage serve

lint: $(STAMP)
	$(VENV)/bin/ruff check poleimage app tests
	$(VENV)/bin/ruff format --check poleimage app tests
	$(VENV)/bin/mypy

test: lint
	$(PY) -m pytest

format: $(STAMP)
	$(VENV)/bin/ruff format poleimage app tests
	$(VENV)/bin/ruff check --fix poleimage app tests

# Reproduces the bundled encoder (poleimage/models/default.pt): a training city of its own seed (never the
# evaluation city), poles tracked without labels, 30 epochs of contrastive training. About 10 minutes here.
TRAIN_DIR := var/train-default
train-default: $(STAMP)
	rm -rf $(TRAIN_DIR)/run $(TRAIN_DIR)/observations.npz
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/city --seed 11 --overwrite
	$(VENV)/bin/poleimage train --data $(TRAIN_DIR)/city --out $(TRAIN_DIR)/run --obs $(TRAIN_DIR)/observations.npz \
		$(TRAIN_ARGS) --json $(TRAIN_DIR)/metrics.json
	cp $(TRAIN_DIR)/run/best.pt poleimage/models/default.pt

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
