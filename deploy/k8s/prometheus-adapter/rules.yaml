# The rule that makes zsg_queue_depth a per-pod custom metric for the HorizontalPodAutoscaler:
# merge it into prometheus-adapter's configuration (the chart's `rules.custom`, or this
# ConfigMap mounted as its --config) in the adapter's namespace.
apiVersion: v1
kind: ConfigMap
metadata:
  name: zsg-serve-adapter-rules
  labels: {app.kubernetes.io/name: zsg-serve}
data:
  config.yaml: |
    rules:
      - seriesQuery: 'zsg_queue_depth{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: namespace}
            pod: {resource: pod}
        name:
          matches: "^zsg_queue_depth$"
          as: "zsg_queue_depth"
        metricsQuery: 'avg(avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
