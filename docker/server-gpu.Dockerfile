# syntax=docker/dockerfile:1
# rwarp render server on an NVIDIA GPU: OpenGL 4.3 through EGL on the NVIDIA driver.
# The image carries the vendor-neutral libglvnd and no Mesa drivers; the NVIDIA Container
# Toolkit mounts the driver's libraries (libEGL_nvidia.so.0 and friends) at run time, and only with the
# `graphics` driver capability, which EGL needs (`compute,utility` alone give CUDA and
# nvidia-smi but no EGL).
# Build and run from the repository root (the build context; see .dockerignore there):
#   docker build -f docker/server-gpu.Dockerfile -t rwarp-server-gpu .
#   docker run --rm --gpus all -e NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility \
#       -p 127.0.0.1:8765:8765 -e RWARP_TOKEN rwarp-server-gpu
# One GPU per server: --gpus device=0, --gpus device=1, ...; see docs/deploy.md.

# --- build: the package installed the way `make` installs it (a venv, pip install .) ---
FROM debian:bookworm-slim AS build
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN python3 -m venv /opt/rwarp \
    && /opt/rwarp/bin/python -m pip install --no-cache-dir .

# --- runtime: Python, libglvnd and the venv, run as a plain user ---
FROM debian:bookworm-slim
# libegl1 + libopengl0: glvnd's dispatch libraries libEGL.so.1 and libOpenGL.so.0, which
# rwarp.common.gl loads. Not libgl1: it pulls in Mesa's GLX, its dri drivers and LLVM (about
# 137 MB). Debian's libegl1 depends on Mesa's EGL loader (libegl-mesa0, a few MB without any
# driver), which stays; glvnd never loads it (__EGL_VENDOR_LIBRARY_FILENAMES below).
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 libegl1 libopengl0 \
    && rm -rf /var/lib/apt/lists/*
# glvnd finds EGL vendors through JSON files. The toolkit mounts the driver libraries but
# not always this file, so the image names the NVIDIA library itself (as NVIDIA's own
# glvnd images do).
RUN mkdir -p /usr/share/glvnd/egl_vendor.d \
    && printf '%s\n' '{"file_format_version": "1.0.0", "ICD": {"library_path": "libEGL_nvidia.so.0"}}' \
        > /usr/share/glvnd/egl_vendor.d/10_nvidia.json
# The group first, with the number USER names (docker/server.Dockerfile says why).
RUN groupadd --system --gid 10001 rwarp \
    && useradd --system --create-home --home-dir /home/rwarp --uid 10001 --gid 10001 \
        --shell /usr/sbin/nologin rwarp \
    && install -d -o rwarp -g rwarp /home/rwarp/out
COPY --from=build /opt/rwarp /opt/rwarp
# NVIDIA_*: read by the NVIDIA Container Toolkit (graphics = the EGL/GL driver libraries).
# __EGL_VENDOR_LIBRARY_FILENAMES: only the NVIDIA vendor, so a container started without a
# GPU fails loudly at its first context instead of quietly rendering on Mesa llvmpipe (the
# CPU). On hosts that install the driver under /usr/local/nvidia (some managed
# Kubernetes), point it at /usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json.
ENV NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility \
    __EGL_VENDOR_LIBRARY_FILENAMES=/usr/share/glvnd/egl_vendor.d/10_nvidia.json \
    LD_LIBRARY_PATH=/usr/local/nvidia/lib64:/usr/local/nvidia/lib \
    PATH=/opt/rwarp/bin:$PATH \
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
# The token comes from RWARP_TOKEN at run time (never baked into the image).
CMD ["rwarp", "serve", "--host", "0.0.0.0"]
