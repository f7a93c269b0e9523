# docker compose -f docker/compose.yaml up --build
# Then: curl 'http://127.0.0.1:7878/scenes/demo/select?q=sofa&mode=multi'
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
volumes:
  lightsplat-data:
