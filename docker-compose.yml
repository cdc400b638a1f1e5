# Redis (persisted) + API + workers on a shared volume + a webhook worker.
#   docker-compose up -d --build --scale worker=4
# The API listens on http://localhost:8000; workers scale freely (no ports, no fixed names).
x-handsplice-env: &handsplice-env
  REDIS_URL: redis://redis:6379/0
  HANDSPLICE_DATA_DIR: /data
  HANDSPLICE_RETENTION_S: "604800"
  HANDSPLICE_WEBHOOK_SECRET: ${HANDSPLICE_WEBHOOK_SECRET:-}  # whsec_<base64>; unset: `notify` is refused
  HANDSPLICE_WEBHOOK_ALLOW_HOSTS: ${HANDSPLICE_WEBHOOK_ALLOW_HOSTS:-}

services:
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", "300", "1"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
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
    environment: *handsplice-env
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
    stop_grace_period: 60s  # a warm shutdown lets the running job finish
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
