# Redis (persisted, password-protected) + API + workers on a shared volume + a webhook worker.
#   echo "REDIS_PASSWORD=$(openssl rand -hex 16)" > .env   # once
#   docker-compose up -d --build --scale worker=4
# The API listens on http://localhost:8000; workers scale freely (no ports, no fixed names).
x-handsplice-env: &handsplice-env
  REDIS_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD, e.g. in .env}@redis:6379/0
  HANDSPLICE_LOST_AFTER_S: "60"  # a job whose worker vanished is re-queued within a minute
  HANDSPLICE_DATA_DIR: /data
  HANDSPLICE_RETENTION_S: "604800"
  HANDSPLICE_WEBHOOK_SECRET: ${HANDSPLICE_WEBHOOK_SECRET:-}  # whsec_<base64>; unset: `notify` is refused
  HANDSPLICE_WEBHOOK_ALLOW_HOSTS: ${HANDSPLICE_WEBHOOK_ALLOW_HOSTS:-}

services:
  redis:
    image: redis:7-alpine
    # Every write in the append-only file within a second: a crash loses at most the last second.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", "300", "1",
              "--requirepass", "${REDIS_PASSWORD:?set REDIS_PASSWORD, e.g. in .env}"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "--no-auth-warning", "-a", "${REDIS_PASSWORD}", "ping"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  api:
    build: .
    image: handsplice:latest
    command: ["handsplice", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    environment: *handsplice-env
    ports:
      - "8000:8000"
    volumes:
      - jobs-data:/data
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
      interval: 15s
      timeout: 5s
      start_period: 20s
      retries: 3
    restart: unless-stopped

  worker:
    build: .
    image: handsplice:latest
    command: ["handsplice", "worker"]
    environment:
      <<: *handsplice-env
      # On `docker stop`, the running job may go on this long; then it is stopped and re-queued at
      # once (another worker resumes it), well before the SIGKILL at stop_grace_period.
      HANDSPLICE_SHUTDOWN_GRACE_S: "45"
    volumes:
      - jobs-data:/data
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "worker", "--check"]
      interval: 30s
      timeout: 10s
      start_period: 30s
      retries: 3
    stop_grace_period: 60s
    restart: unless-stopped

  webhooks:  # webhook deliveries, from their own queue: a slow receiver never holds a splice worker
    build: .
    image: handsplice:latest
    command: ["handsplice", "worker", "--webhooks"]
    environment: *handsplice-env
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "worker", "--check"]
      interval: 30s
      timeout: 10s
      start_period: 10s
      retries: 3
    stop_grace_period: 30s
    restart: unless-stopped

volumes:
  redis-data:
  jobs-data:
