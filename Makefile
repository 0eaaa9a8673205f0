# Two commands on a fresh machine:  `make train` (install + main job), `make test` (install + tests).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  := torch==2.13.0

.PHONY: install train test bench lint clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first: the CPU wheel; an open range with no torch installed would pull a CUDA build
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -e ".[dev,distributed,pettingzoo,rllib]"
	touch $@

install: $(VENV)/.installed

train: install
	$(PY) -m merge_rl.train $(ARGS)

test: install
	$(PY) -m pytest -q $(ARGS)

lint: install
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

bench: install
	$(PY) benchmarks/env_throughput.py $(ARGS)

clean:
	rm -rf $(VENV) runs multirun outputs .pytest_cache
