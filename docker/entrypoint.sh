#!/bin/sh
# Container entry point: check the model file, then exec `tinypose serve` (PID 1 gets the signals).
# Settings come from TINYPOSE_* variables; extra arguments are passed on to `tinypose serve`.
set -eu

model="${TINYPOSE_MODEL_PATH:-}"
if [ -z "$model" ]; then
    echo "entrypoint: TINYPOSE_MODEL_PATH is not set (mount a model and point the variable at it)" >&2
    exit 64
fi
if [ ! -r "$model" ]; then
    echo "entrypoint: model file $model not found or not readable" >&2
    exit 66
fi

exec ${TINYPOSE_BIN:-tinypose} serve --model "$model" \
    --host "${TINYPOSE_HOST:-0.0.0.0}" --port "${TINYPOSE_PORT:-8000}" "$@"
