# The store's stable name for the replicas: zsg-postgres:5432 (headless, for the StatefulSet).
apiVersion: v1
kind: Service
metadata:
  name: zsg-postgres
  labels: {app.kubernetes.io/name: zsg-postgres}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: zsg-postgres}
  ports:
    - {name: postgres, port: 5432, targetPort: postgres, protocol: TCP}
