# API Deployment + Service + PodDisruptionBudget. Pod Security Standards "restricted"
# (tests/deploy/test_deploy_security.py checks it offline). IMAGE: replace the digest
# placeholder with the one `docker build`/`docker push` printed (an immutable reference).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cellsvc-api
  namespace: cellsvc
  labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
  template:
    metadata:
      labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
    spec:
      automountServiceAccountToken: false  # the API never talks to the Kubernetes API
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      initContainers:
        # Migrations before the rollout: the release's migrate Job (migrate-job.yaml, a
        # pre-install/pre-upgrade hook) upgrades the schema; new pods wait here until the
        # schema is at THIS image's head (the check the API does at start).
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
      containers:
        - name: api
          image: registry.example.com/cellsvc:0.1.0@sha256:0000000000000000000000000000000000000000000000000000000000000000
          command: ["cellsvc", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
          ports:
            - {name: http, containerPort: 8000}
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
            - secretRef: {name: cellsvc-metrics}  # CELLSVC_METRICS_TOKEN: /metrics scrapes
          # Slow first start (imports, migrations check): liveness waits for this.
          startupProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 2
            failureThreshold: 60
          # Ready only while the database answers and is migrated (503 otherwise) ...
          readinessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
            failureThreshold: 2
          # ... alive while the event loop answers: /livez is served on the loop itself
          # (no database, no thread pool), so a stuck loop restarts the pod and a database
          # outage does not.
          livenessProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # Two uvicorn processes (~300 MB each with the planners imported) plus one
          # mesh-check child per process (CELLSVC_UPLOAD_CHECK_MEMORY_MB, 1536 MiB cap):
          # an upload's parse cannot take the pod over its limit.
          resources:
            requests: {cpu: 250m, memory: 768Mi}
            limits: {memory: 4Gi}
          securityContext: *restricted
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp  # spooled uploads (up to CELLSVC_MAX_UPLOAD_BYTES each, twice)
          emptyDir: {sizeLimit: 2Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: cellsvc-api
  namespace: cellsvc
  labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
spec:
  selector: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
  ports:
    - {name: http, port: 80, targetPort: http}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: cellsvc-api
  namespace: cellsvc
spec:
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
