# bevtrack tracking service image (`bevtrack serve`).
#
#   docker build -t bevtrack:latest .
#   docker run --rm -p 50051:50051 -p 8080:8080 bevtrack:latest
#
# Not built in CI: the build machines have a Docker CLI but no engine (see deploy/README.md).

# --- builder: the release binary and the ONNX Runtime library --------------------------------
FROM rust:1.95-bookworm AS builder
# protox compiles the proto in build.rs, so no protoc is needed; python3 + pip fetch the ONNX
# Runtime shared library from its PyPI wheel (scripts/fetch-ort.sh).
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-pip \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN scripts/fetch-ort.sh \
 && cargo build --release --locked --bin bevtrack \
 && mkdir -p models \
 && install -D target/release/bevtrack /out/bin/bevtrack \
 && cp third_party/onnxruntime/libonnxruntime.so* /out/ \
 && cp -r models configs /out/

# --- runtime: debian slim, non-root ---------------------------------------------------------
FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && groupadd --system --gid 10001 bevtrack \
 && useradd --system --uid 10001 --gid bevtrack --home-dir /opt/bevtrack --shell /usr/sbin/nologin bevtrack
WORKDIR /opt/bevtrack
COPY --from=builder /out/bin/bevtrack /usr/local/bin/bevtrack
COPY --from=builder /out/libonnxruntime.so* /opt/bevtrack/lib/
COPY --from=builder /out/models /opt/bevtrack/models
COPY --from=builder /out/configs /opt/bevtrack/configs
# Which library file is the real one depends on the wheel's version; one glob picks it.
RUN ln -s "$(ls /opt/bevtrack/lib/libonnxruntime.so.* | head -n 1)" /opt/bevtrack/lib/libonnxruntime.so
ENV BEVTRACK_ORT_LIB=/opt/bevtrack/lib/libonnxruntime.so \
    BEVTRACK_MODELS=/opt/bevtrack/models \
    BEVTRACK_GRPC_ADDR=0.0.0.0:50051 \
    BEVTRACK_HTTP_ADDR=0.0.0.0:8080 \
    BEVTRACK_LOG_FORMAT=json \
    BEVTRACK_SHUTDOWN_GRACE_MS=20000 \
    BEVTRACK_DRAIN_DELAY_MS=5000
USER 10001:10001
EXPOSE 50051 8080
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/livez || exit 1
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/bevtrack"]
CMD ["serve"]
