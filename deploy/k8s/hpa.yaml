apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: bevtrack
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: bevtrack
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    # Scaling in moves sessions (they resume elsewhere); do it slowly.
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
