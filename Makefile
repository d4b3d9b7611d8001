# Set-up and the two everyday jobs. `make demo` and `make test` each create the venv first.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: venv demo test lint typecheck

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	# The CPU build of torch first: a plain `torch` would fetch a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test,ray,keops,tensorboard,wandb,video]"
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(VENV)/bin/sprl reproduce point_mass --profile smoke

test: venv
	$(PY) -m pytest -q

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# mypy on sprlcli/, sprl/ and plugins/, as [tool.mypy] in pyproject.toml sets it up.
typecheck: venv
	$(PY) -m mypy
