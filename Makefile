# Two commands do all set-up on a fresh machine:
#   make demo   creates .venv, installs, runs the Calot-triangle scenario on the dry-run backend
#   make test   creates .venv, installs with the test extras, runs the tests
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench validate clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/spm validate workflows/cholecystectomy.yaml
	$(BIN)/spm run workflows/cholecystectomy.yaml --seed 1

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/validate.py
	$(BIN)/python bench/render.py
	$(BIN)/python bench/perception.py
	$(BIN)/python bench/accuracy.py
	$(BIN)/python bench/scenario.py

clean:
	rm -rf $(VENV) runs build *.egg-info
