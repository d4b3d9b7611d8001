# Set-up and the two everyday jobs. `make demo` and `make test` each create the venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
# Where CPU torch comes from. Empty: the configured package index (CPU wheels on the CI
# machines); elsewhere e.g. TORCH_INDEX=https://download.pytorch.org/whl/cpu.
TORCH_INDEX ?=

.PHONY: venv demo test lint typecheck

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	# The CPU build of torch first: a plain `torch` from PyPI is a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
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
