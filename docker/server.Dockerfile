# syntax=docker/dockerfile:1
# rwarp render server on a CPU host: OpenGL 4.3 through EGL on Mesa llvmpipe, no GPU needed.
# Build and run from the repository root (the build context; see .dockerignore there):
#   docker build -f docker/server.Dockerfile -t rwarp-server .
#   docker run --rm -p 127.0.0.1:8765:8765 -e RWARP_TOKEN rwarp-server
# The same image runs the headless client: `docker run ... rwarp-server rwarp view --headless ...`.
# Settings come from RWARP_* variables (RWARP_TOKEN, RWARP_PORT, RWARP_MAX_SESSIONS,
# RWARP_SCENE_DIR, ...); see docs/deploy.md.

# --- build: the package installed the way `make` installs it (a venv, pip install .) ---
FROM debian:bookworm-slim AS build
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN python3 -m venv /opt/rwarp \
    && /opt/rwarp/bin/python -m pip install --no-cache-dir .

# --- runtime: Python, Mesa EGL (the Makefile's packages) and the venv, run as a plain user ---
FROM debian:bookworm-slim
# libegl1 libegl-mesa0 libgl1-mesa-dri: Mesa's EGL and llvmpipe (as `make system-deps`).
# libopengl0: glvnd's GL entry points without GLX (rwarp.common.gl loads it); the Makefile's
# libgl1 is only for the desktop viewer's window, which a server has not.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3 libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 \
    && rm -rf /var/lib/apt/lists/*
# The group is made first with the same number: `useradd --user-group` would give it the
# next free system gid (999), and `USER 10001:10001` would then run with a gid no group has.
RUN groupadd --system --gid 10001 rwarp \
    && useradd --system --create-home --home-dir /home/rwarp --uid 10001 --gid 10001 \
        --shell /usr/sbin/nologin rwarp \
    && install -d -o rwarp -g rwarp /home/rwarp/out
COPY --from=build /opt/rwarp /opt/rwarp
ENV PATH=/opt/rwarp/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1
# Numeric, so Kubernetes runAsNonRoot can check it without an /etc/passwd lookup.
USER 10001:10001
WORKDIR /home/rwarp
EXPOSE 8765
# Healthy while /health answers {"status": "ok"} (the render thread runs); /health needs
# no token. RWARP_PORT moves the port and the probe follows it.
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python3", "-c", "import json, os, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:%s/health' % os.environ.get('RWARP_PORT', '8765'), timeout=4); raise SystemExit(json.load(r)['status'] != 'ok')"]
# The token comes from RWARP_TOKEN at run time (never baked into the image). The server
# listens on every interface of the container: publish the port deliberately.
CMD ["rwarp", "serve", "--host", "0.0.0.0"]
