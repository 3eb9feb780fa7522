# The shared store's password, read by PostgreSQL (POSTGRES_PASSWORD) and by the replicas, inside
# their ZSG_DATABASE_URL. Not in kustomization.yaml, so that applying the manifests never replaces
# a real password; create it before the first `kubectl apply -k deploy/k8s` with
#   PW="$(openssl rand -hex 16)"
#   kubectl create secret generic zsg-postgres --from-literal=POSTGRES_PASSWORD="$PW" \
#     --from-literal=ZSG_DATABASE_URL="postgres://zsg:$PW@zsg-postgres:5432/zsg"
# or apply a copy of this file with the values replaced.
apiVersion: v1
kind: Secret
metadata:
  name: zsg-postgres
  labels: {app.kubernetes.io/name: zsg-postgres}
type: Opaque
stringData:
  POSTGRES_PASSWORD: change-me
  ZSG_DATABASE_URL: postgres://zsg:change-me@zsg-postgres:5432/zsg
