# Redis (persisted, password-protected) + API + workers on a shared volume + a webhook worker.
#   echo "REDIS_PASSWORD=$(openssl rand -hex 16)" > .env   # once
#   docker-compose up -d --build --scale worker=4
# Or with blobs in S3 instead of the shared volume (profile s3: a SeaweedFS S3 server here; for
# your own S3 set AWS_ENDPOINT_URL / AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY and drop the profile):
#   HANDSPLICE_STORAGE_URL=s3://handsplice/jobs docker-compose --profile s3 up -d --build --scale worker=4
# The API listens on http://localhost:8000; workers scale freely (no ports, no fixed names).
x-s3-credentials: &s3-credentials
  AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID:-handsplice}
  AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY:-handsplice-change-me}

x-handsplice-env: &handsplice-env
  REDIS_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD, e.g. in .env}@redis:6379/0
  HANDSPLICE_LOST_AFTER_S: "60"  # a job whose worker vanished is re-queued within a minute
  HANDSPLICE_DATA_DIR: /data
  HANDSPLICE_RETENTION_S: "604800"
  HANDSPLICE_WEBHOOK_SECRET: ${HANDSPLICE_WEBHOOK_SECRET:-}  # whsec_<base64>; unset: `notify` is refused
  HANDSPLICE_WEBHOOK_ALLOW_HOSTS: ${HANDSPLICE_WEBHOOK_ALLOW_HOSTS:-}
  HANDSPLICE_STORAGE_URL: ${HANDSPLICE_STORAGE_URL:-}  # empty: the jobs-data volume
  AWS_ENDPOINT_URL: ${AWS_ENDPOINT_URL:-http://seaweedfs:8333}
  AWS_REGION: ${AWS_REGION:-us-east-1}
  <<: *s3-credentials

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

  seaweedfs:  # S3 for the blobs (profile s3); the app's AWS credentials are its admin identity
    image: chrislusf/seaweedfs:4.48
    profiles: ["s3"]
    command: ["server", "-filer", "-s3", "-ip.bind=0.0.0.0", "-master.volumePreallocate=false",
              "-master.volumeSizeLimitMB=1024", "-master.telemetry=false",
              "-s3.port.iceberg=0", "-s3.port.lance=0"]
    environment: *s3-credentials
    volumes:
      - s3-data:/data
    healthcheck:
      test: ["CMD", "wget", "-qO-", "http://127.0.0.1:8333/healthz"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 5
    restart: unless-stopped

volumes:
  redis-data:
  jobs-data:
  s3-data:
