apiVersion: apps/v1
kind: Deployment
metadata:
  name: cellsvc-worker
  namespace: cellsvc
  labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: worker}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: worker}
    spec:
      # SIGTERM drains: no new claims, running jobs get CELLSVC_DRAIN_TIMEOUT_S (60 s), then
      # their leases are released. Give the pod more than that before SIGKILL.
      terminationGracePeriodSeconds: 90
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      initContainers:
        # numba only uses a writable cache directory: the compiled kernels baked into the
        # image are copied onto the pod's emptyDir (no compilation in the first job)
        - name: kernels
          image: cellsvc:0.1.0
          command: ["cp", "-a", "/opt/cellsvc/numba-cache/.", "/tmp/numba-cache/"]
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      containers:
        - name: worker
          image: cellsvc:0.1.0
          # One planning process per core requested: scale pods, not --concurrency.
          command: ["cellsvc", "worker", "--concurrency", "1"]
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
          # Workers have no HTTP port; a crashed worker process exits and is restarted,
          # and its job comes back through its lease.
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 3Gi}
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
