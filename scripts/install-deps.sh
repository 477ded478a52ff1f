#!/usr/bin/env bash
# Installs the Debian bookworm packages MDF Serve needs; the one list of them.
# Idempotent: `apt-get update` and `apt-get install` run only when something
# is missing.
#
# Usage: scripts/install-deps.sh [GROUP...]
#   Groups: build (toolchain + server/client/model libraries + tests; PCL,
#                  because the server preprocesses raw camera clouds),
#           sim (Bullet, HDF5, PNG), train (libtorch + OpenBLAS),
#           tools (promtool, yamllint, h2load, python3-yaml for deploy checks),
#           python (the Python client client/python: gRPC, protobuf, numpy,
#                   venv + setuptools/wheel to install it, pytest; h5py and
#                   matplotlib for its examples),
#           container (podman, buildah, debootstrap, runc),
#           fuzz (clang + its libFuzzer/sanitizer runtimes, scripts/fuzz.sh).
#   Default: build sim train tools python (everything but container, fuzz).
set -euo pipefail

declare -A group
group[build]="build-essential cmake ninja-build pkg-config git ccache clang-format
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libabsl-dev libeigen3-dev nlohmann-json3-dev libspdlog-dev prometheus-cpp-dev
  libssl-dev openssl libgtest-dev libgmock-dev libbenchmark-dev curl
  ca-certificates libpcl-dev"
group[sim]="libbullet-dev libbullet-extras-dev liburdfdom-dev libhdf5-dev
  libpng-dev"
# libopenblas0-pthread: without it libtorch silently falls back to reference
# BLAS, about 10x slower. libgloo-dev: the Gloo headers libtorch's
# ProcessGroupGloo.hpp includes (data-parallel training).
group[train]="libtorch-dev libopenblas0-pthread libgloo-dev"
group[tools]="prometheus yamllint nghttp2-client python3 python3-yaml"
# The stubs are generated with build's protoc and grpc_python_plugin
# (protobuf-compiler-grpc); Debian's python3-grpc-tools is too old for the
# contract's proto3 `optional` fields.
group[python]="python3 python3-grpcio python3-protobuf python3-numpy python3-venv
  python3-setuptools python3-wheel python3-pytest python3-h5py python3-matplotlib"
# clang 14 is Debian's default; libclang-rt-14-dev holds libFuzzer and the
# ASan/UBSan runtimes (scripts/fuzz.sh).
group[fuzz]="clang libclang-rt-14-dev"
group[container]="podman buildah debootstrap runc uidmap slirp4netns
  fuse-overlayfs"

selected=("$@")
if ((${#selected[@]} == 0)); then selected=(build sim train tools python); fi
packages=()
for g in "${selected[@]}"; do
  if [[ -z "${group[$g]:-}" ]]; then
    echo "install-deps: unknown group '$g' (build sim train tools python container fuzz)" >&2
    exit 2
  fi
  # shellcheck disable=SC2206  # Word splitting is the point.
  packages+=(${group[$g]})
done

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if ((${#missing[@]} == 0)); then
  echo "install-deps: all ${#packages[@]} packages present (${selected[*]})"
  exit 0
fi

SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
# shellcheck source=scripts/progress_lib.sh
source "$(dirname "${BASH_SOURCE[0]}")/progress_lib.sh"
echo "install-deps: installing ${#missing[@]} packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
echo "install-deps: [1/2] apt-get update"
$SUDO apt-get update -qq
# With their dependencies (a dry run resolves them; it changes nothing).
total=$(apt-get -s install --no-install-recommends "${missing[@]}" 2>/dev/null |
  grep -c '^Inst ' || true)
log="${TMPDIR:-/tmp}/mdf-install-deps.log"
echo "install-deps: [2/2] apt-get install: ${total:-?} packages with" \
  "dependencies (on a fresh machine: minutes; log: $log)"
# apt's machine-readable progress (fd 3) feeds the progress lines; its
# ordinary output goes to the log, shown if it fails.
set +e
{ $SUDO apt-get install -y -q --no-install-recommends -o APT::Status-Fd=3 \
  "${missing[@]}" 3>&1 1>"$log" 2>&1; } | apt_progress "${total:-0}"
rc=${PIPESTATUS[0]}
set -e
if ((rc != 0)); then
  tail -n 40 "$log" >&2
  exit "$rc"
fi
echo "install-deps: installed ${total:-?} packages"
