# Alternative to keda-scaledobject.yaml (use one of the two, not both): a plain HPA on an
# external metric served by an adapter (e.g. prometheus-adapter) from ONE value of the
# database-wide gauge: every API pod exports the same cellsvc_queue_depth, so the adapter
# rule must aggregate with max, never sum:
#   metricsQuery: max(cellsvc_queue_depth)   (exposed as external metric cellsvc_queue_depth)
# Scraping /metrics needs the bearer token CELLSVC_METRICS_TOKEN (Secret cellsvc-metrics).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cellsvc-worker
  namespace: cellsvc
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: cellsvc-worker}
  minReplicas: 2  # = worker.yaml's replicas
  maxReplicas: 16
  metrics:
    - type: External
      external:
        metric:
          name: cellsvc_queue_depth
        target:
          type: AverageValue
          averageValue: "4"  # about 4 queued jobs per worker pod
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300  # long jobs: do not flap
