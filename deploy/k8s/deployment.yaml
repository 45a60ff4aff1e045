apiVersion: apps/v1
kind: Deployment
metadata:
  name: bevtrack
  labels:
    app.kubernetes.io/name: bevtrack
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: bevtrack
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: bevtrack
      annotations:
        # Bump when the configuration changes, so pods roll.
        checksum/config: "0"
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Longer than preStop (5 s) + drain delay (5 s) + shutdown grace (20 s).
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: bevtrack
          image: bevtrack:latest
          args: ["serve"]
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            - name: BEVTRACK_GRPC_ADDR
              value: "0.0.0.0:50051"
            - name: BEVTRACK_HTTP_ADDR
              value: "0.0.0.0:8080"
            - name: BEVTRACK_LOG_FORMAT
              value: json
            - name: BEVTRACK_DRAIN_DELAY_MS
              value: "5000"
            - name: BEVTRACK_SHUTDOWN_GRACE_MS
              value: "20000"
            - name: BEVTRACK_SESSION_IDLE_TIMEOUT_MS
              value: "30000"
            # Sessions survive the loss of a replica: another one takes them over from here
            # (redis.yaml). Unset, sessions live in one replica's memory only.
            - name: BEVTRACK_STATE_STORE
              value: "redis://bevtrack-state:6379/0"
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet:
              path: /livez
              port: http
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            httpGet:
              path: /livez
              port: http
            periodSeconds: 2
            failureThreshold: 30
          lifecycle:
            preStop:
              # Let endpoints and balancers drop the pod before SIGTERM starts the drain.
              exec:
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
