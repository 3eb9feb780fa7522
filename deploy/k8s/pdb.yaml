apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
spec:
  minAvailable: 2
  selector:
    matchLabels: {app.kubernetes.io/name: zsg-serve}
