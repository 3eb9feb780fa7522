apiVersion: v1
kind: Service
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
spec:
  selector: {app.kubernetes.io/name: zsg-serve}
  ports:
    - {name: http, port: 80, targetPort: http, protocol: TCP}
