#!/usr/bin/env bash
# Installs every Debian bookworm package that building, testing and running
# MDF Serve needs. Idempotent: packages already present are skipped by apt, and
# `apt-get update` runs only when some package is missing.
#
# Usage: scripts/install-deps.sh [--with-container]
#   --with-container  also install podman/buildah/debootstrap/runc (deploy CI).
set -euo pipefail

packages=(
  # Toolchain.
  build-essential cmake ninja-build pkg-config git ccache clang-format
  # RPC and core libraries.
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libabsl-dev libeigen3-dev nlohmann-json3-dev libspdlog-dev prometheus-cpp-dev
  # Tests and benchmarks.
  libgtest-dev libgmock-dev libbenchmark-dev
  # Simulation, point clouds, data.
  libbullet-dev libbullet-extras-dev liburdfdom-dev libpcl-dev libhdf5-dev
  libpng-dev
  # Training (CPU libtorch). libopenblas0-pthread: without it libtorch falls
  # back to reference BLAS, about 10x slower.
  libtorch-dev libopenblas0-pthread
  # Deployment checks.
  prometheus yamllint nghttp2-client
)
if [[ "${1:-}" == "--with-container" ]]; then
  packages+=(podman buildah debootstrap runc uidmap slirp4netns fuse-overlayfs)
fi

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if ((${#missing[@]} == 0)); then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
echo "install-deps: installing ${#missing[@]} packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
