# Two entry points, each from nothing: `make demo` runs the main job on the simulator,
# `make test` runs the test suite. Both build .venv (and the Debian libraries MuJoCo needs) first.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.hime-installed
LEROBOT_STAMP := $(VENV)/.hime-lerobot
DEB_STAMP := $(VENV)/.hime-debs
DEBS := libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6 \
        libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8
TASK ?= counting

.PHONY: demo test install lerobot debs lint bench clean

demo: install
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m hime.run --task $(TASK)

test: install lerobot
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m pytest -q -p no:cacheprovider

install: $(STAMP)

$(VENV)/bin/python:
	$(PY) -m venv $(VENV)

$(DEB_STAMP): | $(VENV)/bin/python
	@if ! ldconfig -p | grep -q libEGL.so.1 || ! ldconfig -p | grep -q libOSMesa \
	     || ! ldconfig -p | grep -q libavcodec.so.59; then \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq --no-install-recommends $(DEBS); \
	  else sudo apt-get update -qq && sudo apt-get install -y -qq --no-install-recommends $(DEBS); fi; fi
	touch $@

debs: $(DEB_STAMP)

$(STAMP): pyproject.toml $(DEB_STAMP) | $(VENV)/bin/python
	$(BIN)/pip install -q -e ".[dev]"
	touch $@

# lerobot 0.4.4 pins torch<2.11 (a multi-GB CUDA download here); install it beside the machine's
# CPU torch wheel with --no-deps, then its own requirements. See docs/policies.md.
lerobot: $(LEROBOT_STAMP)

$(LEROBOT_STAMP): requirements/lerobot.txt | $(STAMP)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q --no-deps torchvision==0.28.0 torchcodec==0.13.0 lerobot==0.4.4 openpi-client==0.1.2
	$(BIN)/pip install -q -r requirements/lerobot.txt
	touch $@

lint: install
	$(BIN)/ruff check src tests benchmarks examples

bench: install
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python benchmarks/control_loop.py

clean:
	rm -rf $(VENV) runs .pytest_cache
