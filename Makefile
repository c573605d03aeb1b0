# sb3_naf: `make demo` and `make test` work on a fresh clone (they create .venv and install everything).
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.sb3_naf-installed
# CPU wheel of PyTorch first (an unpinned `torch` would pull a multi-GB CUDA build), then the package.
TORCH_SPEC ?= torch==2.13.0
EXTRAS ?= tests,robotics,plots,zoo,docs
# e.g. make demo DEMO_ARGS="--timesteps 5000"
DEMO_ARGS ?=
export MUJOCO_GL ?= egl

.PHONY: install demo test test-expensive lint format type docs benchmarks report clean

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet "$(TORCH_SPEC)"
	$(PIP) install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m sb3_naf.demo $(DEMO_ARGS)

test: $(STAMP)
	$(PY) -m pytest tests -q --durations=10

test-expensive: $(STAMP)
	$(PY) -m pytest tests -q -m expensive

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/black --check .

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/black .

type: $(STAMP)
	$(VENV)/bin/mypy

# docs/_build/html: the documentation site (Sphinx, MyST, furo), every warning an error
docs: $(STAMP)
	$(VENV)/bin/sphinx-build -W --keep-going -b html docs docs/_build/html

benchmarks: $(STAMP)
	$(PY) benchmarks/throughput.py
	$(PY) benchmarks/threads.py --load
	$(PY) benchmarks/learning.py
	$(PY) benchmarks/exploration.py
	$(PY) benchmarks/domains.py
	$(PY) benchmarks/mpc.py
	$(PY) benchmarks/mpc_mixing.py --samples 30000 --mpc-noise 0 0.02 --threshold -4.5
	$(PY) benchmarks/learning.py --algos naf naf_nopenalty naf_lr1e2 naf_lr1e2_nopenalty --tag mu_penalty --reference naf
	$(PY) benchmarks/acceleration.py --variants naf naf_mpc0.5 naf_imr naf_imr_tau naf_imr_mpc0.5 naf_imr_mpc1 naf_imr_mpc1_tau naf_imr_ensemble td3_imr --samples 10000 --baseline-samples 30000 --threshold -5
	$(PY) benchmarks/acceleration.py --env sb3_naf/Canada2d-v0 --tag acceleration_canada2d --variants naf naf_imr_tau naf_imr_mpc0.5_tau --samples 10000 --baseline-samples 50000
	$(PY) benchmarks/learned_models.py --samples 4000 --eval-every 500
	$(PY) benchmarks/learning.py --envs sb3_naf/CartpoleSwingup-v0 sb3_naf/Reacher3-v0 sb3_naf/Peg-v0 --algos naf ddpg td3 sac --tag table1 --timesteps 10000 --eval-freq 1000 --eval-episodes 10
	$(PY) benchmarks/report.py

# benchmarks/results/README.md from every result file (the paper's Table 1 / Table 2 forms, IQM, how to replicate)
report: $(STAMP)
	$(PY) benchmarks/report.py

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache
