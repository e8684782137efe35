# Run once per release, before rolling out new API/worker images:
#   kubectl -n cellsvc delete job cellsvc-migrate --ignore-not-found && kubectl apply -f migrate-job.yaml
# API and workers refuse to start on an older schema (they exit naming `cellsvc db upgrade`).
apiVersion: batch/v1
kind: Job
metadata:
  name: cellsvc-migrate
  namespace: cellsvc
  labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: migrate}
spec:
  backoffLimit: 3
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: migrate}
    spec:
      restartPolicy: OnFailure
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: migrate
          image: cellsvc:0.1.0
          command: ["cellsvc", "db", "upgrade"]
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
          resources:
            requests: {cpu: 100m, memory: 256Mi}
            limits: {memory: 512Mi}
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true}
