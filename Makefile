# graspstate: two commands set everything up on a fresh Debian 12 machine (as root).
#   make demo   install what is missing, then run the main job on a shipped recording
#   make test   install what is missing, then lint, type-check and run the whole test suite
# A second run skips what is already installed.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# Debian packages the project needs at run time: libapriltag (ctypes), OSMesa (CPU rendering).
APT_PACKAGES := libapriltag3 libosmesa6
INSTALLED := $(VENV)/.installed
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: all setup system-packages demo test lint recordings models schemas clean

all: test

system-packages:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || missing="$$missing $$p"; \
	done; \
	$(PYTHON) -c 'import ensurepip, venv' 2>/dev/null || missing="$$missing python3-venv python3-pip"; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" != 0 ]; then echo "error: need root (or sudo) to apt-get install$$missing" >&2; exit 1; fi; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	fi

$(INSTALLED): pyproject.toml | system-packages
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

setup: system-packages $(INSTALLED)

demo: setup
	$(VENV)/bin/graspstate demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m graspstate.common.schemas --check

test: setup lint
	$(PY) -m pytest -q

# Regenerate shipped assets (deterministic; results are committed).
models: setup
	$(PY) -m graspstate.common.models.make_hand
	$(PY) -m graspstate.common.models.make_objects
	$(PY) -m graspstate.common.models.make_tripod

schemas: setup
	$(PY) -m graspstate.common.schemas

recordings: setup
	$(PY) -m graspstate.services.sim.make_recordings

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .ruff_cache .mypy_cache
