apiVersion: v1
kind: Service
metadata:
  name: bevtrack
  labels:
    app.kubernetes.io/name: bevtrack
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: bevtrack
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: http
      port: 8080
      targetPort: http
      appProtocol: http
