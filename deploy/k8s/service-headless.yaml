# One DNS A record per ready pod: clients that balance themselves (gRPC round_robin over
# dns:///bevtrack-headless:50051, or the fleet client hashing session ids over pod addresses)
# use this instead of the ClusterIP, which pins a connection to one pod.
apiVersion: v1
kind: Service
metadata:
  name: bevtrack-headless
  labels:
    app.kubernetes.io/name: bevtrack
spec:
  clusterIP: None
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
