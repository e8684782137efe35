# Scale workers on queue depth: the API's /metrics exports cellsvc_jobs{state="queued"}.
# Needs an external-metrics adapter (e.g. prometheus-adapter) that serves the Prometheus
# series sum(cellsvc_jobs{state="queued"}) as the external metric cellsvc_jobs_queued.
# keda-scaledobject.yaml is the alternative with KEDA (use one of the two, not both).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cellsvc-worker
  namespace: cellsvc
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: cellsvc-worker}
  minReplicas: 1
  maxReplicas: 16
  metrics:
    - type: External
      external:
        metric:
          name: cellsvc_jobs_queued
        target:
          type: AverageValue
          averageValue: "4"  # about 4 queued jobs per worker pod
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300  # long jobs: do not flap
