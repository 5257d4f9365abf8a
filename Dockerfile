# mpflow job service: `docker compose up` (see docker-compose.yml).
# Build stage: the release binary (protobuf code is generated in pure Rust by
# build.rs, so no protoc is needed).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin mpflow

# Run stage: the binary alone, as an unprivileged user, data in a volume.
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin mpflow \
    && mkdir -p /data && chown mpflow /data
COPY --from=build /src/target/release/mpflow /usr/local/bin/mpflow
USER mpflow
ENV MPFLOW_LISTEN=0.0.0.0:50051 \
    MPFLOW_DATA_DIR=/data
VOLUME /data
EXPOSE 50051
# The standard gRPC health service, asked by the binary itself.
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 \
    CMD ["mpflow", "health", "--addr", "127.0.0.1:50051"]
# SIGTERM: stop accepting, re-queue running jobs, exit within a few seconds.
STOPSIGNAL SIGTERM
ENTRYPOINT ["mpflow"]
CMD ["serve"]
