# The commands of the README. Each sets up .venv first; a second set-up is a no-op
# (the stamp file is newer than pyproject.toml, constraints.txt and this Makefile).
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.mdlt-installed
# The CPU build of PyTorch this install path uses; GPU users install their own torch first.
TORCH  := torch==2.13.0

export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
export MUJOCO_GL ?= egl

# MuJoCo's headless rendering (MUJOCO_GL=egl) needs EGL, OpenGL and Mesa's software renderer.
EGL_PACKAGES := libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri

.PHONY: setup system-deps test test-all lint repro clean-venv

setup: system-deps $(STAMP)

# Installs the Debian packages above when they are missing and we are root; otherwise says how.
system-deps:
	@if ldconfig -p | grep -q libEGL_mesa.so.0 && ldconfig -p | grep -q libOpenGL.so.0 \
	    && ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && apt-get install -y -qq --no-install-recommends $(EGL_PACKAGES); \
	else echo "note: MuJoCo rendering needs: sudo apt-get install $(EGL_PACKAGES)"; fi

# constraints.txt: the exact versions behind dvc.lock (on Python 3.11), so outputs match it byte for byte.
$(STAMP): pyproject.toml constraints.txt Makefile
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check "$(TORCH)"
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[dev]"
	touch $@

# `make test`: the tests but the ones marked slow (a few minutes); `make test-all`: every test, as CI runs.
test: setup
	$(PY) -m pytest -m "not slow"

test-all: setup
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# The runs' training, evaluation and dance_range stages are independent of other runs'. `repro`
# reproduces the shared stages before them, then JOBS `dvc repro -s train@<run> evaluate@<run>
# dance_range@<run>` at a time (-s leaves the shared stages alone, which a parallel call would lock),
# then the rest. MDLT-T's runs, the longer ones, come first in the list.
JOBS ?= $(shell nproc 2>/dev/null || echo 1)

repro: setup
	dvc repro params folds other_music
	dvc stage list --name-only | sed -n 's/^evaluate@//p' \
	    | xargs -I{} -P $(JOBS) dvc --wait-for-lock repro -s train@{} evaluate@{} dance_range@{}
	dvc repro

clean-venv:
	rm -rf $(VENV)
