# The bearer token of the inference routes. Replace the value (or delete this Secret and the
# routes stay open): kubectl create secret generic zsg-serve --from-literal=ZSG_API_KEY=...
apiVersion: v1
kind: Secret
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
type: Opaque
stringData:
  ZSG_API_KEY: change-me
