# The two commands of the README: `make run` and `make test`. Both set up .venv when needed.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint format setup clean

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

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
