# Envoy in front of the bevtrack pods: gRPC on :50051, a session kept on one pod by hashing the
# x-session-id header over a ring (bounded load: no pod above 1.5x the mean).
static_resources:
  listeners:
    - name: grpc
      address:
        socket_address: { address: 0.0.0.0, port_value: 50051 }
      filter_chains:
        - filters:
            - name: envoy.filters.network.http_connection_manager
              typed_config:
                "@type": type.googleapis.com/envoy.extensions.filters.network.http_connection_manager.v3.HttpConnectionManager
                stat_prefix: bevtrack
                codec_type: AUTO
                route_config:
                  name: bevtrack
                  virtual_hosts:
                    - name: bevtrack
                      domains: ["*"]
                      routes:
                        - match: { prefix: "/" }
                          route:
                            cluster: bevtrack
                            # Streams are long-lived: no route timeout.
                            timeout: 0s
                            hash_policy:
                              - header:
                                  header_name: x-session-id
                http_filters:
                  - name: envoy.filters.http.router
                    typed_config:
                      "@type": type.googleapis.com/envoy.extensions.filters.http.router.v3.Router
  clusters:
    - name: bevtrack
      type: STRICT_DNS
      dns_lookup_family: V4_ONLY
      lb_policy: RING_HASH
      ring_hash_lb_config:
        minimum_ring_size: 1024
        hash_function: XX_HASH
      common_lb_config:
        consistent_hashing_lb_config:
          hash_balance_factor: 150
      typed_extension_protocol_options:
        envoy.extensions.upstreams.http.v3.HttpProtocolOptions:
          "@type": type.googleapis.com/envoy.extensions.upstreams.http.v3.HttpProtocolOptions
          explicit_http_config:
            http2_protocol_options: {}
      health_checks:
        - timeout: 1s
          interval: 5s
          unhealthy_threshold: 2
          healthy_threshold: 1
          http_health_check:
            path: /readyz
      load_assignment:
        cluster_name: bevtrack
        endpoints:
          - lb_endpoints:
              - endpoint:
                  # Health is served on the HTTP port, not the gRPC one.
                  health_check_config:
                    port_value: 8080
                  address:
                    # The headless Service resolves to every ready pod.
                    socket_address: { address: bevtrack-headless.default.svc.cluster.local, port_value: 50051 }
