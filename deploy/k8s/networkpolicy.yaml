# Default deny in the namespace; the API takes HTTP on 8000 (from the ingress controller's
# namespace and the monitoring namespace for /metrics); API, workers and the migration
# reach PostgreSQL (5432) and DNS only. Adjust the namespace labels and the database's
# address block to your cluster.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: default-deny
  namespace: cellsvc
spec:
  podSelector: {}
  policyTypes: [Ingress, Egress]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: cellsvc-api-ingress
  namespace: cellsvc
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: cellsvc, app.kubernetes.io/component: api}
  policyTypes: [Ingress]
  ingress:
    - from:
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: ingress-nginx}
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: monitoring}
      ports:
        - {protocol: TCP, port: 8000}
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: cellsvc-egress-db-dns
  namespace: cellsvc
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: cellsvc}
  policyTypes: [Egress]
  egress:
    - to:
        - ipBlock: {cidr: 10.0.0.0/8}  # the PostgreSQL server(s)
      ports:
        - {protocol: TCP, port: 5432}
    - to:
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: kube-system}
      ports:
        - {protocol: UDP, port: 53}
        - {protocol: TCP, port: 53}
