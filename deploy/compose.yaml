# Production-like start on one host:  docker compose -f deploy/compose.yaml up -d --build
# More workers:                       docker compose -f deploy/compose.yaml up -d --scale worker=4
# PostgreSQL, a one-shot migration, the API (2 processes) and N workers, all from the wheel
# image (deploy/Dockerfile). Secrets come from the environment / an .env file next to this
# file: CELLSVC_DB_PASSWORD (required).
# Checked here against the Compose specification's JSON schema (tests/deploy); not run
# (no container runtime on the development machine).
name: cellsvc

x-cellsvc: &cellsvc
  image: cellsvc:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  environment:
    CELLSVC_DATABASE_URL: "postgresql+psycopg://cellsvc:${CELLSVC_DB_PASSWORD:?set CELLSVC_DB_PASSWORD}@db:5432/cellsvc"
    CELLSVC_LOG_LEVEL: INFO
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
    restart: unless-stopped

  migrate:
    <<: *cellsvc
    command: ["cellsvc", "db", "upgrade"]
    restart: "no"
    depends_on:
      db:
        condition: service_healthy

  api:
    <<: *cellsvc
    command: ["cellsvc", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    ports:
      - "127.0.0.1:8000:8000"  # put the TLS proxy in front; do not publish on 0.0.0.0
    tmpfs:
      - /tmp  # spooled uploads
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
    depends_on:
      migrate:
        condition: service_completed_successfully

  worker:
    <<: *cellsvc
    command: ["cellsvc", "worker", "--concurrency", "2"]
    deploy:
      replicas: 2
    stop_signal: SIGTERM
    stop_grace_period: 90s  # drain: CELLSVC_DRAIN_TIMEOUT_S (60 s) + margin
    depends_on:
      migrate:
        condition: service_completed_successfully

volumes:
  pgdata:
