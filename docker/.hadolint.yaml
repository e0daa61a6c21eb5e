# hadolint settings for docker/*.Dockerfile (tests/test_docker.py passes this file).
# Any finding fails, down to info and style.
failure-threshold: style
ignored:
  # DL3008 (pin apt package versions): Debian stable replaces a package version in the
  # archive with each point or security release and drops the old one, so a pinned
  # `libegl-mesa0=22.3.6-1+deb12u1` stops building the day deb12u2 lands (it already has).
  # The base image tag (debian:bookworm-slim) pins the release; apt brings its fixes.
  - DL3008
