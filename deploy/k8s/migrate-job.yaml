# The release's migration, ordered BEFORE the new pods: a Helm/Argo pre-upgrade hook (the
# annotations below), or by hand: apply this Job first, then the Deployments. Either way
# the new API and worker pods wait in their init container (`cellsvc db wait`) until the
# schema is at their image's head, so no new pod runs against an old schema. Migrations
# are additive (expand/contract): the previous release keeps working on the new schema
# during the rollout. Job names are immutable: suffix the release (cellsvc-migrate-0-1-0).
apiVersion: batch/v1
kind: Job
metadata:
  name: cellsvc-migrate-0-1-0
  namespace: cellsvc
  labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: migrate}
  annotations:
    helm.sh/hook: pre-install,pre-upgrade
    helm.sh/hook-delete-policy: before-hook-creation
    argocd.argoproj.io/hook: PreSync
spec:
  backoffLimit: 3
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: migrate}
    spec:
      restartPolicy: OnFailure
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: migrate
          image: registry.example.com/cellsvc:0.1.0@sha256:0000000000000000000000000000000000000000000000000000000000000000
          command: ["cellsvc", "db", "upgrade"]
          envFrom:
            - configMapRef: {name: cellsvc}
            - secretRef: {name: cellsvc-db}
          resources:
            requests: {cpu: 100m, memory: 256Mi}
            limits: {memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities: {drop: [ALL]}
