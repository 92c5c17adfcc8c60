# CPU image of the TinyDETR-Pose service: onnxruntime + FastAPI, no torch.
#   docker build -f docker/Dockerfile -t tinypose:cpu .
#   docker run -p 127.0.0.1:8000:8000 tinypose:cpu                     (the bundled synthetic-YCB-V model)
#   docker run -p 127.0.0.1:8000:8000 -v $PWD/models:/models:ro -e TINYPOSE_MODEL_PATH=/models/model.onnx tinypose:cpu

FROM python:3.11-slim-bookworm AS build
WORKDIR /src
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
COPY pyproject.toml tinypose.py ./
COPY model ./model
COPY training ./training
COPY service ./service
RUN python -m venv /opt/venv \
    && /opt/venv/bin/pip install ".[serve]"

FROM python:3.11-slim-bookworm
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    TINYPOSE_MODEL_PATH=/opt/tinypose/tinydetr_pose_synth_ycbv.onnx \
    TINYPOSE_HOST=0.0.0.0 \
    TINYPOSE_PORT=8000 \
    TINYPOSE_PROVIDERS=CPUExecutionProvider
RUN groupadd --system --gid 10001 tinypose \
    && useradd --system --uid 10001 --gid tinypose --no-create-home --shell /usr/sbin/nologin tinypose
COPY --from=build /opt/venv /opt/venv
COPY model/weights/tinydetr_pose_synth_ycbv.onnx /opt/tinypose/
COPY docker/entrypoint.sh /usr/local/bin/tinypose-entrypoint
USER 10001:10001
EXPOSE 8000
VOLUME ["/models"]
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('TINYPOSE_PORT', '8000') + '/healthz', timeout=2)"]
ENTRYPOINT ["/usr/local/bin/tinypose-entrypoint"]
