# trifocal with Redis and N workers:
#
#   export REDIS_PASSWORD=$(openssl rand -hex 32)       # URL-safe: it goes into REDIS_URL
#   export TRIFOCAL_API_KEYS=$(openssl rand -hex 24)    # comma-separated bearer keys
#   docker compose up -d --build --scale worker=4
#   curl -H "Authorization: Bearer $TRIFOCAL_API_KEYS" http://localhost:8000/readyz
#
# Redis is reachable only on the compose network (no published port) and needs the
# password; its append-only file lives in the named volume redis-data. The API listens
# on all interfaces of its container and is published on port 8000, so API keys are
# required. Workers are scaled with --scale (no container_name, no ports).
#
# Without an image registry (README "Docker"): ./scripts/docker-base, build Redis from
# Dockerfile.redis, then
#   TRIFOCAL_BASE_IMAGE=trifocal-base:bookworm TRIFOCAL_REDIS_IMAGE=trifocal-redis:bookworm \
#     docker compose up -d --build --scale worker=4
# Optional: TRIFOCAL_API_PUBLISH (the host side of the API's port: 8000, or
# 127.0.0.1:8000 for loopback only), PIP_INDEX_URL / PIP_EXTRA_INDEX_URL /
# PIP_TRUSTED_HOST (the image build's pip), and the worker settings passed through below
# (unset: solver_core/settings.py's defaults).

x-trifocal: &trifocal
  build:
    context: .
    args:
      BASE_IMAGE: ${TRIFOCAL_BASE_IMAGE:-python:3.11-slim}
      PIP_INDEX_URL: ${PIP_INDEX_URL:-}
      PIP_EXTRA_INDEX_URL: ${PIP_EXTRA_INDEX_URL:-}
      PIP_TRUSTED_HOST: ${PIP_TRUSTED_HOST:-}
  image: trifocal:local
  restart: unless-stopped
  init: true
  depends_on:
    redis:
      condition: service_healthy

x-redis-url: &redis-url redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD}@redis:6379/0

# The API and the workers read these alike (/readyz counts a worker live by the same
# heartbeat intervals the workers keep); a key without a value passes the variable of
# the shell through when it is set.
x-worker-settings: &worker-settings
  REDIS_URL: *redis-url
  TRIFOCAL_RETRIES:
  TRIFOCAL_WORKER_MONITORING_INTERVAL_S:
  TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S:
  TRIFOCAL_LOG_LEVEL:

services:
  redis:
    image: ${TRIFOCAL_REDIS_IMAGE:-redis:7-alpine}
    # The image's entrypoint starts redis-server as the redis user (Dockerfile.redis:
    # USER redis); redis-server hides its arguments from the process list once started.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec",
              "--requirepass", "${REDIS_PASSWORD:?set REDIS_PASSWORD}"]
    environment:
      REDISCLI_AUTH: ${REDIS_PASSWORD:?set REDIS_PASSWORD}   # redis-cli's password
    volumes:
      - redis-data:/data
    healthcheck:
      # redis-cli exits 0 even on NOAUTH: require the PONG
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 10s
    restart: unless-stopped

  api:
    <<: *trifocal
    command: ["uvicorn", "--factory", "service.app:create_app",
              "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *worker-settings
      TRIFOCAL_API_KEYS: ${TRIFOCAL_API_KEYS:?set TRIFOCAL_API_KEYS (the API is published on a non-loopback address)}
    ports:
      - "${TRIFOCAL_API_PUBLISH:-8000}:8000"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  worker:
    <<: *trifocal
    command: ["python", "-m", "worker"]
    environment:
      <<: *worker-settings
      TRIFOCAL_THREADS: ${TRIFOCAL_THREADS:-1}
    # rq finishes the running job on SIGTERM (warm shutdown); a job still running after
    # this is killed and retried by another worker (TRIFOCAL_RETRIES).
    stop_grace_period: 90s

volumes:
  redis-data:
