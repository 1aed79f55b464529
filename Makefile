# The two commands of the README: `make run` and `make test`. Both set up .venv when needed.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint format setup clean train-default train-segmenter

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

# the tests in as many processes as the machine has cores (four at most), a file's tests in one process (a
# module's simulated towns are made once): 10 min against 15 in one process on this machine's two cores
test: lint
	$(PY) -m pytest -n auto --maxprocesses 4 --dist loadfile

format: $(STAMP)
	$(VENV)/bin/ruff format poleimage app harness tests
	$(VENV)/bin/ruff check --fix poleimage app harness tests

# Trains the bundled models: the segmenter (poleimage/models/segmenter.pt), the encoder
# (poleimage/models/default.pt) and the change scorer (poleimage/models/change_scorer.json).
# `make train-segmenter`: the segmenter of 2026-12-17 (segmenter-341ac5c2d216, taken from the commit that
# bundled it: an HDL-64E city and HDL-32E and VLP-16 towns of the simulator of then, README "Segmentation")
# fine-tuned for 6 epochs on the SemanticKITTI labels of a training city of its own seed (never the
# evaluation city, HDL-64E) and a small town seen by each of the other seven sensors; towns of another seed,
# one per sensor, pick its best epoch. Then `make train-default` goes on: the poles of the city, tracked
# without labels and drawn from the returns the new segmenter calls static, train the encoder for 30
# epochs, contrastive. Last, a city the segmenter never saw (seed 21, five sessions, 100 changes), its
# passes replayed as the service makes them, fits the change scorer. The bundled encoder and change scorer
# are those of the segmenter before (poleimage/models/README.md).
TRAIN_DIR := var/train-default
SEGMENTER_BASE := ac1ea0e8dcc9f345a744534a63f5717d7c5ae8ca
# the segmenter's towns, one per sensor but the city's HDL-64E, in this order (the order of --data decides
# the weights)
SEGMENTER_SENSORS := HDL-32E VLP-16 VLP-32C VLS-128 OS1-64 OS1-128 XT32
# half the side streets narrow, so that the segmenter sees facades 3-6 m away as it does on real streets
# (at the default fifth, the training city of seed 11 has none, and real walls that near were taken for vans)
TRAIN_SIM_ARGS := --narrow-streets 0.5
train-segmenter: $(STAMP)
	rm -rf $(TRAIN_DIR)/segmenter
	mkdir -p $(TRAIN_DIR)
	git show $(SEGMENTER_BASE):poleimage/models/segmenter.pt > $(TRAIN_DIR)/segmenter-base.pt
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/city --seed 11 $(TRAIN_SIM_ARGS) --overwrite
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/townval --size small --seed 14 $(TRAIN_SIM_ARGS) --overwrite
	for s in $(SEGMENTER_SENSORS); do \
		$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/town-$$s --size small --seed 103 --sensor $$s \
			$(TRAIN_SIM_ARGS) --overwrite || exit 1; \
		$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/townval-$$s --size small --seed 14 --sensor $$s \
			$(TRAIN_SIM_ARGS) --overwrite || exit 1; \
	done
	$(VENV)/bin/poleimage train segmenter --init $(TRAIN_DIR)/segmenter-base.pt --lr 1e-3 --epochs 6 \
		--data $(TRAIN_DIR)/city $(foreach s,$(SEGMENTER_SENSORS),--data $(TRAIN_DIR)/town-$(s)) \
		--val $(TRAIN_DIR)/townval $(foreach s,$(SEGMENTER_SENSORS),--val $(TRAIN_DIR)/townval-$(s)) \
		--out $(TRAIN_DIR)/segmenter $(SEGMENTER_ARGS) --json $(TRAIN_DIR)/segmenter.json
	cp $(TRAIN_DIR)/segmenter/best.pt poleimage/models/segmenter.pt

train-default: train-segmenter
	rm -rf $(TRAIN_DIR)/run $(TRAIN_DIR)/observations.npz
	$(VENV)/bin/poleimage train --data $(TRAIN_DIR)/city --out $(TRAIN_DIR)/run --obs $(TRAIN_DIR)/observations.npz \
		$(TRAIN_ARGS) --json $(TRAIN_DIR)/metrics.json
	cp $(TRAIN_DIR)/run/best.pt poleimage/models/default.pt
	$(VENV)/bin/poleimage sim --out $(TRAIN_DIR)/changes --seed 21 --sessions 5 --changes 25 --overwrite
	$(VENV)/bin/poleimage train change-scorer --data $(TRAIN_DIR)/changes --out poleimage/models/change_scorer.json \
		--json $(TRAIN_DIR)/change_scorer.json

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
