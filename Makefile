# Quick start: `make demo` and `make test` work on a fresh clone (they set everything up).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SYSTEM_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1
# A virtual X display and the X libraries GLFW loads, for the viewer's window test.
TEST_PACKAGES := xvfb libxrandr2 libxinerama1 libxcursor1 libxi6

.PHONY: demo test setup system-deps test-deps lint bench deploy-check clean

# The methods with pose prediction (the product's default) and, beside them, stale without
# it: what plain video streaming shows. The last step draws the README's figure from the
# 100 ms run (harness/demo_figure.py; DEMO_FIGURE_TO=docs/images refreshes the README's copy).
DEMO_FIGURE_TO ?=
demo: setup
	$(BIN)/rwarp harness --scene thesis --path orbit --seconds 2 --display-hz 30 \
		--width 256 --height 144 --no-predict \
		--methods stale,stale+predict,diffuse+predict,full+predict \
		--latency-ms 25,50,100 --jitter-ms 10 --keep-frames 15,30,59 --out out/demo
	$(BIN)/python -m rwarp.harness.demo_figure out/demo/latency_100ms \
		$(if $(DEMO_FIGURE_TO),--copy-to $(DEMO_FIGURE_TO))
	@echo "demo: open out/demo/report.html (a real server and client over loopback; one run per one-way latency, 25/50/100 ms, each with its own report); the figure: out/demo/latency_100ms/figure.png"

# Two workers, one per core of the CI machine: many tests wait on sockets and timers more than
# they compute. --dist loadfile keeps each file on one worker (module fixtures run once).
# Measured on the 2-core EPYC: 270 s against 467 s in one process (BENCHMARKS.md, "Test suite").
TEST_WORKERS ?= 2
test: setup test-deps
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: setup
	$(BIN)/ruff check rwarp common server client harness tests bench
	$(BIN)/ruff format --check rwarp common server client harness tests bench
	$(BIN)/mypy

bench: setup
	$(BIN)/python bench/raytrace.py
	$(BIN)/python bench/warp.py
	$(BIN)/python bench/frame_path.py
	$(BIN)/python bench/viewer.py

# The Docker files built and run for real with podman (root, no registry needed; not part
# of `make test`): bench/deploy.py, results in BENCHMARKS.md.
deploy-check: setup
	$(BIN)/python bench/deploy.py

setup: system-deps $(STAMP)

# An EGL vendor library (Mesa's on CPU machines, the GPU driver's elsewhere) and glvnd's GL
# entry points without GLX, libOpenGL.so.0 (rwarp.common.gl; it falls back to libGL.so.1)
# must be present; libgl1 is for the desktop viewer's window (GLX).
system-deps:
	@if ldconfig -p | grep -qE 'libEGL_(mesa|nvidia)\.so' && ldconfig -p | grep -q 'libOpenGL\.so\.0'; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		echo "installing $(SYSTEM_PACKAGES) (Mesa EGL for headless OpenGL)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSTEM_PACKAGES); \
	else \
		echo "missing Mesa EGL: run 'sudo apt-get install $(SYSTEM_PACKAGES)' (Debian/Ubuntu), then retry"; \
		exit 1; \
	fi

# Only the tests need a virtual display (the viewer opens a real window under Xvfb).
test-deps:
	@if command -v Xvfb >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		echo "installing $(TEST_PACKAGES) (virtual display for the viewer test)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(TEST_PACKAGES); \
	else \
		echo "note: no Xvfb; the viewer window test will be skipped (sudo apt-get install $(TEST_PACKAGES))"; \
	fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev,viewer,harness,exr]"
	touch $(STAMP)

clean:
	rm -rf $(VENV) out
