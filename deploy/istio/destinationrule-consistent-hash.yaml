# Soft session affinity under Istio: requests and streams with the same x-session-id go to the
# same pod while the pod set is stable (ring hash; affinity moves when pods are added/removed).
apiVersion: networking.istio.io/v1
kind: DestinationRule
metadata:
  name: bevtrack-session-affinity
spec:
  host: bevtrack.default.svc.cluster.local
  trafficPolicy:
    loadBalancer:
      consistentHash:
        httpHeaderName: x-session-id
        ringHash:
          minimumRingSize: 1024
    connectionPool:
      http:
        # Balance per stream, not per connection.
        maxRequestsPerConnection: 0
        h2UpgradePolicy: UPGRADE
