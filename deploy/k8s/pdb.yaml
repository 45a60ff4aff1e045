apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: bevtrack
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: bevtrack
