# Production-like start on one host:  docker compose -f deploy/compose.yaml up -d --build
# More workers:                       docker compose -f deploy/compose.yaml up -d --scale worker=4
# PostgreSQL, a one-shot migration, the API (2 processes) and N workers, all from the wheel
# image (deploy/Dockerfile). Secrets come from the environment / an .env file next to this
# file: CELLSVC_DB_PASSWORD (required), CELLSVC_METRICS_TOKEN (to scrape /metrics). The
# password is never part of the database URL: libpq reads PGPASSWORD.
# Read-only root filesystems, no capabilities, no privilege escalation, memory/CPU/PID
# limits. Checked here against the Compose specification's JSON schema (tests/deploy); not
# run (no container runtime on the development machine).
name: cellsvc

x-cellsvc: &cellsvc
  image: cellsvc:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  environment:
    CELLSVC_DATABASE_URL: "postgresql+psycopg://cellsvc@db:5432/cellsvc"
    PGPASSWORD: "${CELLSVC_DB_PASSWORD:?set CELLSVC_DB_PASSWORD}"
    CELLSVC_METRICS_TOKEN: "${CELLSVC_METRICS_TOKEN:-}"
    CELLSVC_LOG_LEVEL: INFO
  read_only: true
  tmpfs:
    - /tmp
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  pids_limit: 512
  restart: unless-stopped

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: cellsvc
      POSTGRES_DB: cellsvc
      POSTGRES_PASSWORD: "${CELLSVC_DB_PASSWORD:?set CELLSVC_DB_PASSWORD}"
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U cellsvc -d cellsvc"]
      interval: 5s
      timeout: 3s
      retries: 20
    security_opt: ["no-new-privileges:true"]
    mem_limit: 2g
    cpus: 2
    restart: unless-stopped

  migrate:
    <<: *cellsvc
    command: ["cellsvc", "db", "upgrade"]
    restart: "no"
    mem_limit: 512m
    cpus: 1
    depends_on:
      db:
        condition: service_healthy

  api:
    <<: *cellsvc
    command: ["cellsvc", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    ports:
      - "127.0.0.1:8000:8000"  # put the TLS proxy in front; do not publish on 0.0.0.0
    # 2 processes + one capped mesh-check child each (CELLSVC_UPLOAD_CHECK_MEMORY_MB)
    mem_limit: 4g
    cpus: 2
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/livez', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
    depends_on:
      migrate:
        condition: service_completed_successfully

  worker:
    <<: *cellsvc
    command: ["cellsvc", "worker", "--concurrency", "2"]
    environment:
      CELLSVC_DATABASE_URL: "postgresql+psycopg://cellsvc@db:5432/cellsvc"
      PGPASSWORD: "${CELLSVC_DB_PASSWORD:?set CELLSVC_DB_PASSWORD}"
      CELLSVC_LOG_LEVEL: INFO
      CELLSVC_WORKER_ALIVE_FILE: /tmp/cellsvc-worker.alive
    # numba writes only to a writable cache: a named volume, filled from the image's
    # compiled kernels on first use (the root filesystem stays read-only)
    volumes:
      - numba:/opt/cellsvc/numba-cache
    healthcheck:
      test: ["CMD", "cellsvc", "alive", "--file", "/tmp/cellsvc-worker.alive", "--max-age", "120"]
      interval: 30s
      timeout: 10s
      retries: 3
    mem_limit: 6g
    cpus: 2
    deploy:
      replicas: 2
    stop_signal: SIGTERM
    stop_grace_period: 90s  # drain: CELLSVC_DRAIN_TIMEOUT_S (60 s) + margin
    depends_on:
      migrate:
        condition: service_completed_successfully

volumes:
  pgdata:
  numba:
