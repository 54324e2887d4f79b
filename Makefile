# VoxAfford-ROS: every set-up step the project needs, idempotent and quick when up to date.
#   make test   set up, then lint and run the whole test suite
#   make demo   set up, then run the demo (see README)
#   make bench  set up, then run the benchmarks
#   make train  set up, then train the shipped model from nothing and evaluate it (resumable)
# Set-up: Debian packages (when missing) -> .venv with pinned requirements -> voxafford_interfaces
# built with cmake into .venv -> this package installed (editable) with its ament index entries.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test

PYTHON_SYSTEM ?= python3.11
VENV := $(CURDIR)/.venv
PY := $(VENV)/bin/python
BUILD := $(CURDIR)/build
STAMPS := $(BUILD)/stamps
APT_PACKAGES := cmake make g++ libusb-1.0-0 python3.11-venv libegl1 libegl-mesa0 libgl1-mesa-dri

# --- The one place that sets the ROS 2 environment of every process the project starts -------
# (tests, nodes started by tests, the demo, benchmarks), and of a user's shell: `make setup`
# writes the same values to .venv/setup.bash (`source .venv/setup.bash`). DDS discovery stays on
# loopback; no network at run time (nothing may download weights or data). Fast DDS reads
# config/fastdds.xml: clouds cross processes in a shared-memory segment large enough for them,
# UDP on loopback only.
ROS_ENV := ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
  FASTRTPS_DEFAULT_PROFILES_FILE=$(CURDIR)/config/fastdds.xml \
  HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
$(foreach assignment,$(ROS_ENV),$(eval export $(assignment)))
# Logs and ROS state in build/ (setup.bash: unless the shell has its own ROS_HOME).
ROS_HOME_DEFAULT := $(BUILD)/ros_home
export ROS_HOME := $(ROS_HOME_DEFAULT)
export ROS_LOG_DIR := $(ROS_HOME_DEFAULT)/log
# The ament index and CMake find the ROS packages in the venv (setup.bash prepends it, and
# .venv/bin to PATH, so that every node starts by its name).
export AMENT_PREFIX_PATH := $(VENV)
# Make only: each make invocation gets its own domain so that concurrent runs do not see each
# other (a shell that sourced setup.bash keeps its ROS_DOMAIN_ID, 0 by default).
export ROS_DOMAIN_ID := $(shell echo $$(( $$(od -An -N2 -tu2 /dev/urandom) % 100 + 1 )))
export PIP_DISABLE_PIP_VERSION_CHECK := 1
export VOXAFFORD_CACHE ?= $(HOME)/.cache/voxafford

INTERFACE_SOURCES := $(shell find voxafford_interfaces -type f 2>/dev/null)

.PHONY: test pytest demo bench train lint format setup setup-unlocked clean distclean

# Set-up runs under a lock: make invocations started side by side (several terminals, CI jobs)
# take turns, so that none installs into .venv while another is half-way through the same step.
setup:
	@mkdir -p $(BUILD)
	@flock $(BUILD)/setup.lock $(MAKE) --no-print-directory setup-unlocked

setup-unlocked: $(STAMPS)/package $(VENV)/setup.bash

# A user's shell in one line, `source .venv/setup.bash`: the ROS environment above.
# It also names .venv/colcon_defaults.yaml, so that `colcon build` gets the wheels' include fix.
$(VENV)/setup.bash: Makefile tools/write_setup_bash.py tools/cmake/fix_wheel_includes.cmake $(STAMPS)/venv
	$(PY) tools/write_setup_bash.py --venv $(VENV) --ros-home $(ROS_HOME_DEFAULT) \
	  --cmake-include tools/cmake/fix_wheel_includes.cmake $(ROS_ENV)

$(STAMPS)/apt: Makefile
	@mkdir -p $(STAMPS)
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' "$$p" 2>/dev/null | grep -q "ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "==> installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" -eq 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	@touch $@

$(STAMPS)/venv: requirements.txt requirements-ros.txt requirements-python.txt requirements-nodeps.txt $(STAMPS)/apt
	@[ -x $(PY) ] || { echo "==> creating $(VENV)"; $(PYTHON_SYSTEM) -m venv $(VENV); }
	@echo "==> installing pinned Python requirements into $(VENV)"
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -r requirements-nodeps.txt
	@touch $@

$(STAMPS)/interfaces: $(INTERFACE_SOURCES) tools/cmake/fix_wheel_includes.cmake $(STAMPS)/venv
	@echo "==> building voxafford_interfaces with cmake into $(VENV)"
	@mkdir -p $(BUILD)/voxafford_interfaces
	cd $(BUILD)/voxafford_interfaces && PATH=$(VENV)/bin:$$PATH cmake -S $(CURDIR)/voxafford_interfaces -B . \
	  -DCMAKE_PREFIX_PATH=$(VENV) -DCMAKE_INSTALL_PREFIX=$(VENV) -DPython3_EXECUTABLE=$(PY) \
	  -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release \
	  -DCMAKE_PROJECT_INCLUDE=$(CURDIR)/tools/cmake/fix_wheel_includes.cmake > cmake-configure.log \
	  || { cat cmake-configure.log; exit 1; }
	cd $(BUILD)/voxafford_interfaces && PATH=$(VENV)/bin:$$PATH cmake --build . -j2 > cmake-build.log \
	  && cmake --install . > cmake-install.log || { tail -50 cmake-build.log; exit 1; }
	$(PY) -c "from voxafford_interfaces.srv import DetectAffordance, Pick, PlanGrasps; from voxafford_interfaces.action import Pick"
	@touch $@

$(STAMPS)/package: setup.py setup.cfg package.xml resource/voxafford_ros $(shell find config launch -type f 2>/dev/null) $(STAMPS)/interfaces
	@echo "==> installing voxafford_ros (editable) into $(VENV)"
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(PY) tools/install_ament_resources.py --prefix $(VENV)
	@touch $@

lint: $(STAMPS)/venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMPS)/venv
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

test: setup lint pytest

# The test suite alone, e.g. `make pytest PYTEST_ARGS="test/adapters -x"`.
pytest: setup
	@echo "==> tests (ROS_DOMAIN_ID=$(ROS_DOMAIN_ID), discovery $(ROS_AUTOMATIC_DISCOVERY_RANGE))"
	$(PY) -m pytest $(PYTEST_ARGS)

demo: setup
	$(PY) -m voxafford_ros.demo $(DEMO_ARGS)

bench: setup
	@for b in bench/*.py; do echo "==> $$b"; $(PY) $$b $(BENCH_ARGS); done

# The shipped model from nothing: data, every stage, the evaluation tables (runs/reproduce/
# results.md); run it again after an interruption to continue. `TRAIN_ARGS="--ship"` then copies
# the model to voxafford_core/checkpoints/small, `--ablations no_fusion lora` adds stage-2 variants.
train: setup
	$(PY) -m voxafford_core.training.reproduce $(TRAIN_ARGS)

# One benchmark, e.g. `make bench-pick BENCH_ARGS="--trials 2"`.
bench-%: setup
	$(PY) bench/$*.py $(BENCH_ARGS)

clean:
	rm -rf $(BUILD) .pytest_cache .ruff_cache .hypothesis

distclean: clean
	rm -rf $(VENV)
