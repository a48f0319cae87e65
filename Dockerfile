# photonstore service image: build with the locked dependency set, run as a non-root user
# with the data folder on a volume.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin photonstore

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin photonstore \
 && mkdir -p /data && chown photonstore /data
COPY --from=build /src/target/release/photonstore /usr/local/bin/photonstore
USER photonstore
VOLUME /data
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["/usr/local/bin/photonstore"]
CMD ["serve", "--addr", "0.0.0.0:8080", "--data", "/data"]
