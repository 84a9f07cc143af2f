# Set-up and entry points. `make repro` and `make test` work on a fresh machine: they create the
# virtual environment when it is missing and install the pinned packages first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: setup repro test bench gpu-check params clean-venv readme sweep-large

# pip byte-compiles what it installs on one core; compileall does it on all of them (about half a
# minute less on 2 cores). Like pip, it passes over the few files it cannot compile (torch ships
# some in newer Python syntax), hence the `|| true`. The byte-code matters where
# PYTHONDONTWRITEBYTECODE is set: no import would then cache it, and every stage would pay it.
$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet --no-compile -e ".[dev]"
	$(PY) -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	touch $(STAMP)

setup: $(STAMP)

# `dvc repro`, with independent stages run JOBS at a time (scripts/repro.py: the same bytes as a
# serial run; its stages' logs go to logs/repro/). It stops before any stage where params.yaml asks
# for bf16 on a CPU without bf16 instructions; REPRO_FLAGS=--allow-emulated-bf16 runs anyway.
JOBS ?= 2
REPRO_FLAGS ?=
repro: setup
	$(PY) scripts/repro.py --jobs $(JOBS) $(REPRO_FLAGS)
	$(PY) -m shapepose.reporting.readme README.md reports/tables --docs docs

# One pytest worker per core; each test file stays on one worker (module fixtures run once); the
# slowest tests are listed at the end, to see what sets the suite's pace.
test: setup
	$(VENV)/bin/pytest -q -n auto --dist loadfile --durations=15

bench: setup
	$(PY) -m benchmarks

# The paper profile's networks on the CUDA device present (exits 1 where there is none).
gpu-check: setup
	$(PY) scripts/gpu_check.py

# ce against triplet at 79 and 600 CAD models (profile large, full-b32) -> reports/large_cad.md
# (scripts/large_cad_sweep.py; about 45 minutes on this 2-core machine under load, README's
# "Large CAD databases"; folders under experiments/large_cad/).
sweep-large: setup
	$(PY) scripts/large_cad_sweep.py

# Compose conf/ into params.yaml (what `dvc exp run` does with Hydra enabled).
params: setup
	$(PY) -m shapepose.compose > params.yaml

clean-venv:
	rm -rf $(VENV)

# Copy the committed tables into README.md (between the results markers) after `dvc repro`, and
# the stage times and the claims into the docs pages that carry their markers (docs/performance.md,
# docs/results.md).
readme: setup
	$(PY) -m shapepose.reporting.readme README.md reports/tables --docs docs
