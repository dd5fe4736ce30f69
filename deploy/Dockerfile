# The pachs binary and its shipped weights, for deploy/k8s (build from the repository root:
# docker build -f deploy/Dockerfile -t pachs:latest .).
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked && strip target/release/pachs

FROM debian:bookworm-slim
COPY --from=build /src/target/release/pachs /usr/local/bin/pachs
COPY --from=build /src/weights /opt/pachs/weights
WORKDIR /opt/pachs
ENTRYPOINT []
