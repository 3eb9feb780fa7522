apiVersion: apps/v1
kind: Deployment
metadata:
  name: zsg-serve
  labels: {app.kubernetes.io/name: zsg-serve}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: zsg-serve}
  strategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zsg-serve}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Longer than the preStop pause plus ZSG_SHUTDOWN_TIMEOUT_S: requests in flight finish.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: zsg-serve
          image: zsg-serve:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - {name: http, containerPort: 8080, protocol: TCP}
          envFrom:
            - configMapRef: {name: zsg-serve}
            - secretRef: {name: zsg-serve, optional: true}
          env:
            # The fleet's shared store (postgres-statefulset.yaml): captures and bundles reach
            # every replica. The replica's name in its records is the pod's.
            - name: ZSG_DATABASE_URL
              valueFrom:
                secretKeyRef: {name: zsg-postgres, key: ZSG_DATABASE_URL}
            - name: ZSG_REPLICA_NAME
              valueFrom:
                fieldRef: {fieldPath: metadata.name}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 1
            failureThreshold: 60
          lifecycle:
            # Endpoints drop the pod before it stops taking connections.
            preStop:
              exec: {command: ["sleep", "5"]}
          resources:
            # Sized from measurements (README, "Run on Kubernetes"): the request above the RSS
            # under steady load, the limit above the ceiling the memory budgets hold under
            # hostile load; two cores for the two model instances.
            requests: {cpu: "2", memory: 256Mi}
            limits: {memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            # Fine-tuning jobs and the bundles fetched from the shared store (the captures live there).
            - {name: data, mountPath: /var/lib/zsg}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: data
          emptyDir: {}
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
