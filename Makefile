# rvt_ros: `make install`, `make test`, `make demo`. Works on a fresh Debian 12 with Python 3.11 and apt.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
APT_PACKAGES := libusb-1.0-0 libgl1 libgomp1
# The CPU wheel of torch at hand; without the pin pip pulls a multi-GB CUDA build.
TORCH  ?= torch==2.13.0
export HF_HUB_OFFLINE := 1

.PHONY: install install-maniskill test test-all demo bench gpu-check clean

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

# ManiSkill3's tasks (rvt_ros.sim.maniskill, maniskill_node) in an environment of their own, beside
# the default one, which stays as it is: mani-skill pins mplib 0.1.1, which needs numpy < 2. SAPIEN
# renders on the CPU through Mesa 25's Vulkan driver (Debian 12's Mesa 22.3 is refused): it comes
# from bookworm-backports and is unpacked into the environment, so the system's Mesa is unchanged.
MS_VENV  := .venv-maniskill
MS_PY    := $(MS_VENV)/bin/python
MS_STAMP := $(MS_VENV)/.installed
MS_APT   := libvulkan1 libllvm15 libdrm2 libelf1 libexpat1 libzstd1 libwayland-client0 libx11-xcb1 \
            libxcb-dri3-0 libxcb-present0 libxcb-randr0 libxcb-shm0 libxcb-sync1 libxcb-xfixes0 libxshmfence1
MS_DEBS  := mesa-vulkan-drivers libdrm2 libdrm-amdgpu1
BACKPORTS_SOURCE := /etc/apt/sources.list.d/bookworm-backports.sources
# What maniskill_node and the demonstration recorder import beside ManiSkill (from setup.py's install_requires).
MS_NODE_PACKAGES := "ros-jazzy-rclpy[fastrtps]" ros-jazzy-common-interfaces "scipy>=1.11" "jsonschema>=4.20" "pyyaml>=6" "rosbags>=0.10"

install-maniskill: $(MS_STAMP)

$(MS_STAMP): setup.py
	@SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	if [ ! -f $(BACKPORTS_SOURCE) ]; then \
	  printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' | $$SUDO tee $(BACKPORTS_SOURCE) >/dev/null; \
	fi; \
	$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $(MS_APT)
	test -x $(MS_PY) || $(PYTHON) -m venv $(MS_VENV)
	rm -rf $(MS_VENV)/vulkan && mkdir -p $(MS_VENV)/vulkan/debs
	cd $(MS_VENV)/vulkan/debs && apt-get download -qq -t bookworm-backports $(MS_DEBS) 2>&1 | grep -v "unsandboxed" || true
	for d in $(MS_VENV)/vulkan/debs/*.deb; do dpkg -x $$d $(MS_VENV)/vulkan; done
	printf '{"file_format_version": "1.0.1", "ICD": {"library_path": "%s", "api_version": "1.4.305"}}\n' \
	  "$(abspath $(MS_VENV))/vulkan/usr/lib/x86_64-linux-gnu/libvulkan_lvp.so" > $(MS_VENV)/vulkan/lvp_icd.json
	$(MS_PY) -m pip install -q --upgrade pip
	$(MS_PY) -m pip install -q "$(TORCH)"
	$(MS_PY) -m pip install -q --no-deps -e .
	$(MS_PY) -m pip install -q $(MS_NODE_PACKAGES) $$($(MS_PY) -c 'import importlib.metadata as m; print(" ".join(r.split(";")[0] for r in m.requires("rvt_ros") if r.endswith("extra == \"maniskill\"")))')
	touch $(MS_STAMP)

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
	rm -rf $(VENV) $(MS_VENV) build install log *.egg-info demo_output bench_output
