# docker compose -f docker/compose.yaml up              the service (default: the bundled model in model/weights/)
# docker compose -f docker/compose.yaml --profile loadtest run --rm loadtest
services:
  tinypose:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: tinypose:cpu
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      TINYPOSE_MODEL_PATH: /models/${TINYPOSE_MODEL_FILE:-tinydetr_pose_synth_ycbv.onnx}
      TINYPOSE_API_KEY: ${TINYPOSE_API_KEY:-}
      TINYPOSE_MAX_CONCURRENCY: "1"
      TINYPOSE_QUEUE_SIZE: "16"
    volumes:
      - ${TINYPOSE_MODEL_DIR:-../model/weights}:/models:ro
    read_only: true
    tmpfs:
      - /tmp  # multipart uploads above 1 MiB spool to a temporary file
    security_opt:
      - no-new-privileges:true
    cap_drop: [ALL]
    restart: unless-stopped
    # SIGTERM drains (at most TINYPOSE_DRAIN_TIMEOUT_S, 10 s), then waits up to 10 s for connections.
    stop_grace_period: 25s
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
      interval: 15s
      timeout: 3s
      start_period: 60s
      retries: 3

  loadtest:
    profiles: [loadtest]
    image: tinypose:cpu
    depends_on:
      tinypose:
        condition: service_healthy
    network_mode: "service:tinypose"  # the load test talks to 127.0.0.1 only
    volumes:
      - ${TINYPOSE_MODEL_DIR:-../model/weights}:/models:ro
      - ../loadtest:/loadtest:ro
    entrypoint: ["python", "/loadtest/loadtest.py"]
    command: ["--url", "http://127.0.0.1:8000", "--mode", "concurrency", "--concurrency", "4",
              "--duration", "30", "--model", "/models/${TINYPOSE_MODEL_FILE:-tinydetr_pose_synth_ycbv.onnx}"]
