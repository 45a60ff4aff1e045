# The state store the replicas share (serve --state-store): one Redis without persistence, so
# sessions survive a replica, not the store itself. Size it at the snapshot size × sessions:
# a car's track is about 110 KB (bench failover), at most ~130 KB plus two crops with the
# default 8,192-point model cap, so 1,024 sessions take ~130 MB; every applied frame rewrites
# its session's snapshot (~110 KB × frames/s of the fleet). For a store that survives its own
# node, use a managed Redis or Valkey, or Sentinel, and point BEVTRACK_STATE_STORE at it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: bevtrack-state
  labels:
    app.kubernetes.io/name: bevtrack-state
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: bevtrack-state
  template:
    metadata:
      labels:
        app.kubernetes.io/name: bevtrack-state
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
      containers:
        - name: redis
          image: redis:7-alpine
          args: ["--save", "", "--appendonly", "no", "--maxmemory", "1gb", "--maxmemory-policy", "volatile-ttl"]
          ports:
            - name: redis
              containerPort: 6379
              protocol: TCP
          readinessProbe:
            exec:
              command: ["redis-cli", "ping"]
            periodSeconds: 5
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              memory: 1280Mi
---
apiVersion: v1
kind: Service
metadata:
  name: bevtrack-state
  labels:
    app.kubernetes.io/name: bevtrack-state
spec:
  selector:
    app.kubernetes.io/name: bevtrack-state
  ports:
    - name: redis
      port: 6379
      targetPort: redis
