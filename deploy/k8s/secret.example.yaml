# The bearer tokens, as the Deployment reads them (optional): ZSG_API_KEY for grounding (give it
# to the robots and the ROS node; without it grounding is open) and ZSG_ADMIN_KEY for
# administration (fine-tuning, reloading, rolling back, writing captures: give it to operators
# only; without it the pods, which listen beyond loopback, refuse administration with 403).
# Not in kustomization.yaml, so that applying the manifests never replaces a real key; create it with
#   kubectl create secret generic zsg-serve --from-literal=ZSG_API_KEY="$(openssl rand -hex 16)" \
#     --from-literal=ZSG_ADMIN_KEY="$(openssl rand -hex 16)"
# or apply a copy of this file with the values replaced.
apiVersion: v1
kind: Secret
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
type: Opaque
stringData:
  ZSG_API_KEY: change-me
  ZSG_ADMIN_KEY: change-me-too
