# Discern's production shape: the API, workers, PostgreSQL and Redis, with named volumes.
#
#   POSTGRES_PASSWORD=... docker compose up -d --build     # start; `docker compose logs api` shows the sign-in URL
#   docker compose up -d --scale worker=4                  # more workers on the same queue
#   docker compose exec api discern token create --name Ada --role labeler
#
# Files (uploads, models, exports) live in the `data` volume, shared by the API and the workers on this host;
# for workers on other machines point DISCERN_BLOB_URL at an S3-compatible store instead (see the README).

name: discern

x-discern-env: &discern-env
  DISCERN_DATABASE_URL: postgresql+psycopg://discern:${POSTGRES_PASSWORD:-discern}@postgres:5432/discern
  DISCERN_REDIS_URL: redis://redis:6379/0
  DISCERN_DATA_DIR: /data

x-discern: &discern
  build: .
  image: discern:latest
  restart: unless-stopped
  volumes:
    - data:/data
  depends_on:
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy
    migrate:
      condition: service_completed_successfully

services:
  # Applies the migrations once per `up`; the API and workers refuse a schema that is behind.
  migrate:
    build: .
    image: discern:latest
    command: ["discern", "db", "upgrade"]
    environment:
      <<: *discern-env
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    <<: *discern
    command: ["discern", "serve", "--host", "0.0.0.0", "--no-worker"]
    environment:
      <<: *discern-env
      DISCERN_PUBLIC_URL: ${DISCERN_PUBLIC_URL:-http://localhost:8000}
    ports:
      - "${HTTP_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=5).status != 200)"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

  # Scalable: no fixed name or port. A stopped worker gives its running job back to the queue.
  worker:
    <<: *discern
    command: ["discern", "worker"]
    environment:
      <<: *discern-env
      DISCERN_WORKER_ALIVE_FILE: /tmp/discern-worker.alive
    stop_grace_period: 60s
    healthcheck:
      test: ["CMD", "discern", "worker", "--check"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s

  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: discern
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-discern}
      POSTGRES_DB: discern
    volumes:
      - db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "discern", "-d", "discern"]
      interval: 5s
      timeout: 5s
      retries: 10

  # The queue carries only job ids (the jobs table is the truth), but keep it across restarts anyway.
  redis:
    image: redis:7
    restart: unless-stopped
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - queue:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 10

volumes:
  data:
  db:
  queue:
