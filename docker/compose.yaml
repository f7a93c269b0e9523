# docker compose -f docker/compose.yaml up --build
# Then: curl 'http://127.0.0.1:7878/scenes/demo/select?q=sofa&mode=multi'
#
# The distributed mode (docs/distributed.md): NATS JetStream on a volume, two api replicas
# behind nginx on 127.0.0.1:7880, a CPU worker and a GPU worker (NVIDIA runtime):
#   docker compose -f docker/compose.yaml --profile distributed up --build nats api-1 api-2 proxy worker-cpu worker-gpu
# (naming the services leaves out the single-process `lightsplat` above; drop worker-gpu on a
# host without an NVIDIA GPU, and scale CPU workers with --scale worker-cpu=N).
x-distributed: &distributed
  build:
    context: ..
    dockerfile: docker/Dockerfile
  profiles: ["distributed"]
  depends_on:
    nats:
      condition: service_healthy
  stop_signal: SIGTERM
  stop_grace_period: 30s
  restart: unless-stopped
services:
  lightsplat:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["serve", "--demo"]
    ports:
      - "127.0.0.1:7878:7878"
    volumes:
      - lightsplat-data:/data
    environment:
      LIGHTSPLAT_WORKERS: "1"
      LIGHTSPLAT_QUEUE: "16"
      # LIGHTSPLAT_API_KEY_FILE: /run/secrets/lightsplat_api_key
      # LIGHTSPLAT_MODEL: /models/ViT-B-16-laion2b_s34b_b88k/model.onnx  (mount it; see models/README.md)
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:7878/healthz"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 30s
    restart: unless-stopped
    # NVIDIA GPU (once the GPU backend lands): uncomment, with the NVIDIA Container Toolkit.
    # deploy:
    #   resources:
    #     reservations:
    #       devices: [{driver: nvidia, count: 1, capabilities: [gpu, compute, graphics, utility]}]

  # ---- The distributed mode (profile "distributed").
  nats:
    image: nats:2.10-alpine
    profiles: ["distributed"]
    command: ["-js", "-sd", "/data", "-m", "8222"]
    volumes:
      - nats-data:/data
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "-", "http://127.0.0.1:8222/healthz?js-enabled-only=true"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped
  api-1: &api
    <<: *distributed
    command: ["serve", "--nats", "nats://nats:4222", "--role", "api", "--resident-budget", "4294967296"]
    volumes:
      - api-1-cache:/data
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:7878/healthz"]
      interval: 10s
      timeout: 3s
      retries: 3
  api-2:
    <<: *api
    volumes:
      - api-2-cache:/data
  proxy:
    image: nginx:1.27-alpine
    profiles: ["distributed"]
    depends_on: [api-1, api-2]
    ports:
      - "127.0.0.1:7880:80"
    volumes:
      - ./nginx-distributed.conf:/etc/nginx/conf.d/default.conf:ro
    restart: unless-stopped
  worker-cpu:
    <<: *distributed
    command: ["serve", "--nats", "nats://nats:4222", "--role", "worker", "--backend", "cpu"]
    # The working copy only: inputs and fields come from NATS (no named volume, so
    # --scale worker-cpu=N works).
    tmpfs:
      - /data
  worker-gpu:
    <<: *distributed
    command: ["serve", "--nats", "nats://nats:4222", "--role", "worker", "--backend", "gpu"]
    tmpfs:
      - /data
    environment:
      NVIDIA_DRIVER_CAPABILITIES: compute,graphics,utility
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu, compute, graphics, utility]}]
volumes:
  lightsplat-data:
  nats-data:
  api-1-cache:
  api-2-cache:
