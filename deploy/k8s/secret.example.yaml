# The bearer token of the inference routes, as the Deployment reads it (optional: without the
# Secret the routes stay open). Not in kustomization.yaml, so that applying the manifests never
# replaces a real key; create it with
#   kubectl create secret generic zsg-serve --from-literal=ZSG_API_KEY="$(openssl rand -hex 16)"
# or apply a copy of this file with the value replaced.
apiVersion: v1
kind: Secret
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
type: Opaque
stringData:
  ZSG_API_KEY: change-me
