# rwarp with Docker Compose. Run from the repository root; see docs/deploy.md.
#
# One server and the headless client harness against it:
#   export RWARP_TOKEN=$(openssl rand -hex 16)
#   docker compose -f docker/compose.yml up --build            # server + one harness run
#   docker compose -f docker/compose.yml run --rm harness      # the harness again
#
# Profile "scaled": three servers behind nginx (sticky sessions), clients use port 8080:
#   docker compose -f docker/compose.yml --profile scaled up --build -d balancer
#   docker compose -f docker/compose.yml --profile scaled run --rm harness-scaled
#
# Profile "gpu": the server on an NVIDIA GPU, clients use port 8766:
#   docker compose -f docker/compose.yml --profile gpu up --build -d server-gpu
#
# RWARP_TOKEN is required (the servers listen on every container interface). RWARP_CPUS
# (default 2) is the CPU share of each server and its llvmpipe thread count;
# RWARP_MAX_SESSIONS (default 4) the sessions each server accepts; RWARP_BIND (default
# 127.0.0.1) the host address the published ports listen on.

name: rwarp

x-build: &build
  context: ..
  dockerfile: docker/server.Dockerfile

x-token: &token
  RWARP_TOKEN: ${RWARP_TOKEN:?set RWARP_TOKEN to a shared secret (docs/deploy.md)}

# The image's HEALTHCHECK, spelled out so compose and its tests see it.
x-healthcheck: &healthcheck
  test:
    - CMD
    - python3
    - -c
    - "import json, os, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:%s/health' % os.environ.get('RWARP_PORT', '8765'), timeout=4); raise SystemExit(json.load(r)['status'] != 'ok')"
  interval: 5s
  timeout: 5s
  start_period: 30s
  retries: 3

x-render: &render
  image: rwarp-server:latest
  build: *build
  command: [rwarp, serve, --host, 0.0.0.0]
  environment:
    <<: *token
    RWARP_MAX_SESSIONS: ${RWARP_MAX_SESSIONS:-4}
    # llvmpipe starts one thread per host CPU unless told; match the CPU share.
    LP_NUM_THREADS: ${RWARP_CPUS:-2}
  cpus: ${RWARP_CPUS:-2}
  init: true
  restart: unless-stopped
  stop_grace_period: 15s
  security_opt: [no-new-privileges:true]
  cap_drop: [ALL]
  healthcheck: *healthcheck

x-harness: &harness
  image: rwarp-server:latest
  build: *build
  environment:
    <<: *token
    LP_NUM_THREADS: ${RWARP_CPUS:-2}
  cpus: ${RWARP_CPUS:-2}
  init: true
  restart: "no"
  security_opt: [no-new-privileges:true]
  cap_drop: [ALL]
  # The image's HEALTHCHECK probes a server; the harness is a client.
  healthcheck:
    disable: true
  volumes:
    - harness-out:/home/rwarp/out

services:
  server:
    <<: *render
    ports:
      - ${RWARP_BIND:-127.0.0.1}:8765:8765

  harness:
    <<: *harness
    command:
      - rwarp
      - view
      - --headless
      - --server
      - ws://server:8765/ws
      - --scene
      - thesis
      - --path
      - orbit
      - --frames
      - "90"
      - --fps
      - "10"
      - --out
      - /home/rwarp/out/single
    depends_on:
      server:
        condition: service_healthy

  # --- profile "gpu": the server on an NVIDIA GPU (NVIDIA Container Toolkit) ------------
  # `capabilities: [gpu]` leaves NVIDIA_DRIVER_CAPABILITIES to the image (graphics,compute,
  # utility); a list naming driver capabilities replaces it and must include graphics.
  server-gpu:
    <<: *render
    image: rwarp-server-gpu:latest
    build:
      context: ..
      dockerfile: docker/server-gpu.Dockerfile
    profiles: [gpu]
    environment:
      <<: *token
      RWARP_MAX_SESSIONS: ${RWARP_MAX_SESSIONS:-4}
    cpus: ${RWARP_GPU_CPUS:-2}
    ports:
      - ${RWARP_BIND:-127.0.0.1}:8766:8765
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["${RWARP_GPU:-0}"]
              capabilities: [gpu]

  # --- profile "scaled": N render servers behind nginx --------------------------------
  # Each render-K is one server (one GPU or one CPU share). To add one, copy a block, add it
  # to the balancer's depends_on, and write the upstream for the new count:
  #   python3 docker/nginx_upstreams.py N > /tmp/nginx.conf && mv /tmp/nginx.conf docker/nginx.conf
  render-1:
    <<: *render
    profiles: [scaled]

  render-2:
    <<: *render
    profiles: [scaled]

  render-3:
    <<: *render
    profiles: [scaled]

  balancer:
    image: nginx:1.28-alpine
    profiles: [scaled]
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - ${RWARP_BIND:-127.0.0.1}:8080:8080
    restart: unless-stopped
    healthcheck:
      # /health of the server that the probe's own key (127.0.0.1) maps to.
      test: [CMD, wget, -q, -O, /dev/null, http://127.0.0.1:8080/health]
      interval: 5s
      timeout: 5s
      retries: 3
    depends_on:
      render-1:
        condition: service_healthy
      render-2:
        condition: service_healthy
      render-3:
        condition: service_healthy

  harness-scaled:
    <<: *harness
    profiles: [scaled]
    command:
      - rwarp
      - view
      - --headless
      - --server
      - ws://balancer:8080/ws
      - --scene
      - thesis
      - --path
      - orbit
      - --frames
      - "90"
      - --fps
      - "10"
      - --out
      - /home/rwarp/out/scaled
    depends_on:
      balancer:
        condition: service_healthy

volumes:
  harness-out:
