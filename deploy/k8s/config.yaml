# Non-secret settings (CELLSVC_* variables, see cellsvc/settings.py). The database URL
# carries NO password: libpq reads it from PGPASSWORD, a Secret you create yourself, e.g.:
#   kubectl -n cellsvc create secret generic cellsvc-db --from-literal=PGPASSWORD='...'
#   kubectl -n cellsvc create secret generic cellsvc-metrics \
#     --from-literal=CELLSVC_METRICS_TOKEN="$(openssl rand -hex 32)"
#   kubectl -n cellsvc create secret generic cellsvc-keda-pg --from-literal=PGPASSWORD='...'
apiVersion: v1
kind: Namespace
metadata:
  name: cellsvc
  labels:
    # enforced by the API server (Pod Security Admission)
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/enforce-version: v1.30
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: cellsvc
  namespace: cellsvc
data:
  CELLSVC_DATABASE_URL: "postgresql+psycopg://cellsvc@pg.internal:5432/cellsvc?sslmode=verify-full"
  CELLSVC_LOG_LEVEL: "INFO"
  CELLSVC_LEASE_SECONDS: "30"
  CELLSVC_DRAIN_TIMEOUT_S: "60"
  CELLSVC_MAX_BODY_BYTES: "10000000"
  CELLSVC_MAX_UPLOAD_BYTES: "100000000"
  CELLSVC_UPLOAD_CHECK_MEMORY_MB: "1536"
  OPENBLAS_NUM_THREADS: "1"
  # writable (the root filesystem is read-only): the worker's init container copies the
  # kernels the image baked (/opt/cellsvc/numba-cache) here
  NUMBA_CACHE_DIR: /tmp/numba-cache
