# zsg-serve on Kubernetes: `kubectl apply -k deploy/k8s` (README: "Run on Kubernetes").
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
  - prometheus-adapter-rules.yaml
