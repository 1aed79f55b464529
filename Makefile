# The two commands of the README: `make run` and `make test`. Both set up .venv when needed.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint format setup clean train-default

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh $(VENV)
	touch $(STAMP)

setup: $(STAMP)

# make run HOST=0.0.0.0 PORT=8080: listen for robots on other machines (the default: this machine only)
HOST ?= 127.0.0.1
PORT ?= 8000
run: $(STAMP)
	$(VENV)/bin/poleimage serve --host $(HOST) --port $(PORT)

lint: $(STAMP)
	$(VENV)/bin/ruff check poleimage app harness tests
	$(VENV)/bin/ruff format --check poleimage app harness tests
	$(VENV)/bin/mypy

test: lint
	$(PY) -m pytest

format: $(STAMP)
	$(VENV)/bin/ruff format poleimage app harness tests
	$(VENV)/bin/ruff check --fix poleimage app harness tests

# Reproduces the bundled models: the segmenter (poleimage/models/segmenter.pt), the encoder
# (poleimage/models/default.pt) and the change scorer (poleimage/models/change_scorer.json). A training city
# of its own seed (never the evaluation city) and two small towns seen by the other beam layouts train the
# segmenter on their SemanticKITTI labels (a third town of its own seed picks its best epoch); then the poles
# of the city, tracked without labels and drawn from the returns the new segmenter calls static, train the
# encoder for 30 epochs, contrastive. Last, a city the segmenter never saw (seed 21, five sessions, 100
# changes), its passes replayed as the service makes them, fits the change scorer.
TRAIN_DIR := var/train-default
# half the side streets narrow, so that the segmenter sees facades 3-6 m away as it does on real streets
# (at the default fifth, the training city of seed 11 has none, and real walls that near were taken for vans)
TRAIN_SIM_ARGS := --narrow-streets 0.5
train-default: $(STAMP)
	rm -rf $(TRAIN_DIR)/run $(TRAIN_DIR)/segmenter $(TRAIN_DIR)/observations.npz
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/city --seed 11 $(TRAIN_SIM_ARGS) --overwrite
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/town32 --size small --seed 12 --sensor HDL-32E $(TRAIN_SIM_ARGS) --overwrite
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/town16 --size small --seed 13 --sensor VLP-16 $(TRAIN_SIM_ARGS) --overwrite
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/townval --size small --seed 14 $(TRAIN_SIM_ARGS) --overwrite
	$(VENV)/bin/poleimage train segmenter --data $(TRAIN_DIR)/city --data $(TRAIN_DIR)/town32 \
		--data $(TRAIN_DIR)/town16 --val $(TRAIN_DIR)/townval --out $(TRAIN_DIR)/segmenter \
		$(SEGMENTER_ARGS) --json $(TRAIN_DIR)/segmenter.json
	cp $(TRAIN_DIR)/segmenter/best.pt poleimage/models/segmenter.pt
	$(VENV)/bin/poleimage train --data $(TRAIN_DIR)/city --out $(TRAIN_DIR)/run --obs $(TRAIN_DIR)/observations.npz \
		$(TRAIN_ARGS) --json $(TRAIN_DIR)/metrics.json
	cp $(TRAIN_DIR)/run/best.pt poleimage/models/default.pt
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/changes --seed 21 --sessions 5 --changes 25 --overwrite
	$(VENV)/bin/poleimage train change-scorer --data $(TRAIN_DIR)/changes --out poleimage/models/change_scorer.json \
		--json $(TRAIN_DIR)/change_scorer.json

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
