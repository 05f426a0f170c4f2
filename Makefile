# Two entry points on a fresh machine:  `make demo`  and  `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench mutants mutants-fast clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned to the CPU build on this disk, so that stable-baselines3's torch range is already met
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test,can,rl,ray]'
	touch $(STAMP)

demo: install
	$(VENV)/bin/regen demo --out out/demo

lint: install
	$(VENV)/bin/ruff check .

# one pytest worker per core; a file's tests stay on one worker, so its module fixtures are built once
test: install lint
	$(VENV)/bin/pytest -q -n auto --dist loadfile

# mutation testing (docs/testing.md): every mutant of mutants/*.toml, or only the CI subset (fast = true)
mutants: install
	$(PY) tools/mutants.py $(MUTANTS_ARGS)

mutants-fast: install
	$(PY) tools/mutants.py --fast $(MUTANTS_ARGS)

bench: install
	$(PY) benchmarks/plant_throughput.py
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/train_throughput.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
