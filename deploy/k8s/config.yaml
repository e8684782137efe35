# Non-secret settings (CELLSVC_* variables, see cellsvc/settings.py). The database URL is a
# Secret you create yourself, e.g.:
#   kubectl -n cellsvc create secret generic cellsvc-db \
#     --from-literal=CELLSVC_DATABASE_URL='postgresql+psycopg://cellsvc:...@pg.internal:5432/cellsvc?sslmode=verify-full'
apiVersion: v1
kind: Namespace
metadata:
  name: cellsvc
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: cellsvc
  namespace: cellsvc
data:
  CELLSVC_LOG_LEVEL: "INFO"
  CELLSVC_LEASE_SECONDS: "30"
  CELLSVC_DRAIN_TIMEOUT_S: "60"
  CELLSVC_MAX_BODY_BYTES: "10000000"
  CELLSVC_MAX_UPLOAD_BYTES: "100000000"
  OPENBLAS_NUM_THREADS: "1"
  # writable (the root filesystem is read-only): the worker's init container copies the
  # kernels the image baked (/opt/cellsvc/numba-cache) here
  NUMBA_CACHE_DIR: /tmp/numba-cache
