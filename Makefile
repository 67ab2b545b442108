# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create (or update, when pyproject.toml changes) the virtual environment in .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test venv clean safety

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,cluster]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/relay-sim run --out runs/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# docs/SAFETY.md: every hardening test (slow ones too) records its measured figures,
# then relay-sim safety-report renders the document from its template.
safety: $(STAMP)
	$(BIN)/python -m pytest -q -m "slow or not slow" tests/hardening \
		--figures docs/safety/figures.json
	$(BIN)/relay-sim safety-report

clean:
	rm -rf $(VENV) build *.egg-info
