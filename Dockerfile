# Build and run photonstore. (No Docker engine runs on the project's own machines; this file
# is for users who have one.)
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked

FROM debian:bookworm-slim
COPY --from=build /src/target/release/photonstore /usr/local/bin/photonstore
COPY --from=build /src/static /srv/photonstore/static
COPY --from=build /src/scenes /srv/photonstore/scenes
WORKDIR /srv/photonstore
EXPOSE 8080
ENTRYPOINT ["photonstore"]
CMD ["serve", "--addr", "0.0.0.0:8080", "--data", "/srv/photonstore/data"]
