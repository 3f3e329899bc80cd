# rvt_ros: `make install`, `make test`, `make demo`. Works on a fresh Debian 12 with Python 3.11 and apt.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
APT_PACKAGES := libusb-1.0-0 libgl1 libgomp1
# The CPU wheel of torch at hand; without the pin pip pulls a multi-GB CUDA build.
TORCH  ?= torch==2.13.0
export HF_HUB_OFFLINE := 1

.PHONY: install test test-all demo bench gpu-check clean

install: $(STAMP)

$(STAMP): setup.py package.xml
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "apt: installing$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

# Fast tests plus a representative few slow end-to-end tests (see pytest.ini markers).
test: install
	$(PY) -m pytest -q test -m "not slow or ci"

# Everything, slow end-to-end tests included.
test-all: install
	$(PY) -m pytest -q test

# The shipped checkpoint when there is one, else an untrained model (the episode then fails, and says so).
# The default scene (task, variation, seed) is rvt_ros/ros/demo/run.py's; TASK= VARIATION= SEED= COMMAND= override it.
TASK      ?=
VARIATION ?=
SEED      ?=
COMMAND   ?=
CHECKPOINT ?=
demo: install
	$(VENV)/bin/rvt-ros demo --out demo_output $(if $(TASK),--task $(TASK)) $(if $(VARIATION),--variation $(VARIATION)) \
	  $(if $(SEED),--seed $(SEED)) $(if $(COMMAND),--command "$(COMMAND)") $(if $(CHECKPOINT),--checkpoint $(CHECKPOINT)) \
	  $(if $(or $(CHECKPOINT),$(wildcard checkpoints/*/config.json)),,--allow-untrained)

bench: install
	for b in sim render control model train record; do $(VENV)/bin/rvt-ros bench $$b --out bench_output || exit 1; done
	$(VENV)/bin/rvt-ros bench decision --out bench_output
	$(VENV)/bin/rvt-ros bench experts --out bench_output

# The GPU path on a CUDA machine (docs/training.md): checks against the CPU and timings, synthetic data.
# Needs only torch and numpy, so it runs from the source tree with whatever python has a CUDA torch
# (no install). SELF_TEST=1: the same code, tiny, on the CPU (make test runs it).
GPU_PYTHON ?= $(if $(wildcard $(PY)),$(PY),python3)
GPU_OUT    ?= bench_output
gpu-check:
	$(GPU_PYTHON) -m rvt_ros.benchmarks.gpu --out $(GPU_OUT) $(if $(SELF_TEST),--self-test)

clean:
	rm -rf $(VENV) build install log *.egg-info demo_output bench_output
