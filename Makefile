# Two set-up commands (README): `make serve` runs the service with the bundled model, `make test` the tests.
# Both build their own virtual environment; torch is pinned and installed first so that no CUDA build is pulled.
PYTHON ?= python3
VENV ?= .venv
TORCH_VERSION ?= 2.13.0
HOST ?= 127.0.0.1
PORT ?= 8000
MODEL ?= model/weights/tinydetr_pose_synth_ycbv.onnx
BIN := $(VENV)/bin

.PHONY: serve test lint venv-serve venv-dev openapi bench

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

venv-serve: $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[serve]"

venv-dev: $(BIN)/python
	$(BIN)/python -m pip install -q "torch==$(TORCH_VERSION)"
	$(BIN)/python -m pip install -q -e ".[train,serve,dev]"

serve: venv-serve
	$(BIN)/tinypose serve --model $(MODEL) --host $(HOST) --port $(PORT)

lint: venv-dev
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/shellcheck scripts/*.sh .ci/run docker/*.sh

test: venv-dev lint
	$(BIN)/python -m pytest -q --durations=15

openapi: venv-dev
	$(BIN)/tinypose openapi --output openapi.yaml
