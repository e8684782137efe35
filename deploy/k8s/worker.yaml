# Worker Deployment + PodDisruptionBudget, Pod Security Standards "restricted". The
# replica count is the scaler's (keda-scaledobject.yaml or hpa.yaml): spec.replicas equals
# their minimum so an apply does not fight the autoscaler.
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
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      initContainers:
        # the schema at this image's head first (migrate-job.yaml runs before the rollout)
        - name: schema
          image: registry.example.com/cellsvc:0.1.0@sha256:0000000000000000000000000000000000000000000000000000000000000000
          command: ["cellsvc", "db", "wait", "--timeout", "900"]
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
          resources:
            requests: {cpu: 50m, memory: 128Mi}
            limits: {memory: 256Mi}
          securityContext: &restricted
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities: {drop: [ALL]}
        # numba only uses a writable cache directory: the compiled kernels baked into the
        # image are copied onto the pod's emptyDir (no compilation in the first job)
        - name: kernels
          image: registry.example.com/cellsvc:0.1.0@sha256:0000000000000000000000000000000000000000000000000000000000000000
          command: ["cp", "-a", "/opt/cellsvc/numba-cache/.", "/tmp/numba-cache/"]
          resources:
            requests: {cpu: 50m, memory: 64Mi}
            limits: {memory: 128Mi}
          securityContext: *restricted
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      containers:
        - name: worker
          image: registry.example.com/cellsvc:0.1.0@sha256:0000000000000000000000000000000000000000000000000000000000000000
          # One planning process per core requested: scale pods, not --concurrency.
          command: ["cellsvc", "worker", "--concurrency", "1"]
          env:
            - {name: CELLSVC_WORKER_ALIVE_FILE, value: /tmp/cellsvc-worker.alive}
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
          # The worker touches its alive file in its loop and in the heartbeat of a running
          # job (every lease/3 s, database up or not): a hung worker is restarted, a long
          # job or a database outage is not. Its job comes back through its lease.
          startupProbe:
            exec: {command: ["cellsvc", "alive", "--file", "/tmp/cellsvc-worker.alive", "--max-age", "120"]}
            periodSeconds: 5
            timeoutSeconds: 10
            failureThreshold: 60
          livenessProbe:
            exec: {command: ["cellsvc", "alive", "--file", "/tmp/cellsvc-worker.alive", "--max-age", "120"]}
            periodSeconds: 30
            timeoutSeconds: 10
            failureThreshold: 3
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 3Gi}
          securityContext: *restricted
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: cellsvc-worker
  namespace: cellsvc
spec:
  # A drained node hands running jobs back (SIGTERM drain); keep one worker serving.
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: worker}
