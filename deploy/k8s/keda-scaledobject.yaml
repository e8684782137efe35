# Scale workers on queue depth with KEDA (keda.sh), read from the ONE source of it: the
# database (the postgresql scaler counts queued jobs). Not from /metrics: every API pod
# exports the same database-wide gauge, so a sum over pods counts the queue once per pod.
# Use this or hpa.yaml, not both. minReplicaCount = worker.yaml's replicas.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: cellsvc-worker
  namespace: cellsvc
spec:
  scaleTargetRef:
    name: cellsvc-worker
  minReplicaCount: 2
  maxReplicaCount: 16
  cooldownPeriod: 300
  triggers:
    - type: postgresql
      metadata:
        host: pg.internal
        port: "5432"
        userName: cellsvc_keda  # a read-only role: GRANT SELECT ON jobs (deploy/README.md)
        dbName: cellsvc
        sslmode: verify-full
        query: "SELECT count(*) FROM jobs WHERE state = 'queued'"
        targetQueryValue: "4"  # about 4 queued jobs per worker pod
      authenticationRef:
        name: cellsvc-keda-pg
---
apiVersion: keda.sh/v1alpha1
kind: TriggerAuthentication
metadata:
  name: cellsvc-keda-pg
  namespace: cellsvc
spec:
  secretTargetRef:
    - {parameter: password, name: cellsvc-keda-pg, key: PGPASSWORD}
