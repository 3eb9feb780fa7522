# ZSG_ settings (README, "Settings"); every flag of `zsg serve` is also one of these.
apiVersion: v1
kind: ConfigMap
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
data:
  ZSG_LOG: info
  # The Deployment's terminationGracePeriodSeconds (30) covers the preStop pause (5) and this.
  ZSG_SHUTDOWN_TIMEOUT_S: "10"
  # One model instance per CPU the pod requests.
  ZSG_INSTANCES: "2"
  ZSG_MAX_CONNECTIONS: "1024"
