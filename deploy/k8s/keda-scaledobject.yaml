# Alternative to hpa.yaml with KEDA (keda.sh): the Prometheus scaler reads queue depth
# from the series the API exports on /metrics. Use one of the two, not both.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: cellsvc-worker
  namespace: cellsvc
spec:
  scaleTargetRef:
    name: cellsvc-worker
  minReplicaCount: 1
  maxReplicaCount: 16
  cooldownPeriod: 300
  triggers:
    - type: prometheus
      metadata:
        serverAddress: http://prometheus.monitoring.svc:9090
        query: sum(cellsvc_jobs{state="queued"})
        threshold: "4"
