# Scales on CPU and on the batcher's queue depth (zsg_queue_depth, from /metrics through the
# Prometheus adapter: prometheus-adapter/rules.yaml).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: zsg-serve}
  minReplicas: 3
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
    - type: Pods
      pods:
        metric: {name: zsg_queue_depth}
        target: {type: AverageValue, averageValue: "4"}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
