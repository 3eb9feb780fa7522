# The fleet's shared store: one PostgreSQL with its data on a volume that outlives the pod. The
# replicas keep captures, what they taught and the bundle registry here (README, "Several
# replicas"); grounding never waits on it, so a restart of this pod costs teaching a few seconds
# and grounding nothing. Its password comes from the zsg-postgres Secret
# (postgres-secret.example.yaml says how to make it).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: zsg-postgres
  labels: {app.kubernetes.io/name: zsg-postgres}
spec:
  serviceName: zsg-postgres
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: zsg-postgres}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zsg-postgres}
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: postgres
          image: docker.io/library/postgres:16-bookworm
          imagePullPolicy: IfNotPresent
          ports:
            - {name: postgres, containerPort: 5432, protocol: TCP}
          env:
            - {name: POSTGRES_USER, value: zsg}
            - {name: POSTGRES_DB, value: zsg}
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef: {name: zsg-postgres, key: POSTGRES_PASSWORD}
            # A directory below the mount point: the volume's root may hold lost+found.
            - {name: PGDATA, value: /var/lib/postgresql/data/pgdata}
          readinessProbe:
            exec: {command: ["pg_isready", "-U", "zsg", "-d", "zsg"]}
            periodSeconds: 2
            failureThreshold: 2
          livenessProbe:
            exec: {command: ["pg_isready", "-U", "zsg", "-d", "zsg"]}
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: data, mountPath: /var/lib/postgresql/data}
            - {name: run, mountPath: /var/run/postgresql}
      volumes:
        - name: run
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: data
        labels: {app.kubernetes.io/name: zsg-postgres}
      spec:
        accessModes: [ReadWriteOnce]
        # Frames of the captures and every bundle put in service (each file once): size it to
        # ZSG_CAPTURE_MAX_MIB plus a few bundles.
        resources:
          requests: {storage: 10Gi}
