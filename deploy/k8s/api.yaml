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
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: api
          image: cellsvc:0.1.0
          command: ["cellsvc", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
          ports:
            - {name: http, containerPort: 8000}
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
          # Ready only while the database answers and is migrated (503 otherwise) ...
          readinessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
            failureThreshold: 2
          # ... but alive as long as the process serves: a database outage must not make
          # Kubernetes restart every API pod.
          livenessProbe:
            tcpSocket: {port: http}
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {memory: 1536Mi}
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp  # spooled uploads (up to CELLSVC_MAX_UPLOAD_BYTES each)
          emptyDir: {sizeLimit: 1Gi}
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
