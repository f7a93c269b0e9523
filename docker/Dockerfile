# LightSplat query server image. Build from the repository root:
#   docker build -f docker/Dockerfile -t lightsplat .
#   docker run -p 7878:7878 -v lightsplat-data:/data lightsplat serve --demo
# Both stages install through the scripts CI runs (scripts/setup.sh,
# scripts/install-system-packages.sh), so CI exercises the image's install steps.
#
# NVIDIA GPUs: the GPU backend (wgpu on Vulkan) needs the host's NVIDIA Vulkan driver inside the
# container: run with the NVIDIA Container Toolkit, `--gpus all` and
# `-e NVIDIA_DRIVER_CAPABILITIES=compute,graphics,utility` (graphics mounts the Vulkan ICD).
# Without a GPU the server runs on the CPU rasterizer.

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY scripts/install-system-packages.sh scripts/
RUN bash scripts/install-system-packages.sh build
COPY . .
ENV LIGHTSPLAT_CACHE=/opt/lightsplat/cache
RUN bash scripts/setup.sh && cargo build --release --locked

FROM debian:bookworm-slim AS runtime
COPY scripts/install-system-packages.sh /tmp/
RUN bash /tmp/install-system-packages.sh runtime && rm -rf /var/lib/apt/lists/* /tmp/install-system-packages.sh
COPY --from=build /src/target/release/lightsplat /usr/local/bin/lightsplat
COPY --from=build /opt/lightsplat/cache /opt/lightsplat/cache
COPY --from=build /src/models /opt/lightsplat/models
ENV LIGHTSPLAT_CACHE=/opt/lightsplat/cache \
    LIGHTSPLAT_MODEL=/opt/lightsplat/models/test-encoder/model.onnx \
    LIGHTSPLAT_ADDR=0.0.0.0:7878 \
    LIGHTSPLAT_DATA=/data
VOLUME /data
EXPOSE 7878
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s \
    CMD curl -fsS http://127.0.0.1:7878/healthz || exit 1
ENTRYPOINT ["lightsplat"]
CMD ["serve"]
