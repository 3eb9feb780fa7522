# zsg-serve on Kubernetes: `kubectl apply -k deploy/k8s` (README: "Run on Kubernetes"), after the
# zsg-postgres Secret (postgres-secret.example.yaml) exists. The
# Prometheus adapter's rule (prometheus-adapter/rules.yaml) is not applied here: it belongs in the
# adapter's own configuration, in the adapter's namespace.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
  - postgres-statefulset.yaml
  - postgres-service.yaml
