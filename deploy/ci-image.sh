#!/usr/bin/env bash
# Builds the server image from deploy/Dockerfile with podman and checks it for
# real: the container starts, turns healthy, answers GetModelInfo and
# SampleActions through a published port, exposes /metrics, and stops cleanly
# on SIGTERM within the drain deadline. Run by .ci/run after the unit tests.
#
# No Docker engine or registry here (TOOLCHAIN.md): rootful podman with runc,
# and a bookworm base image made locally with debootstrap, tagged as the
# Dockerfile's FROM.
#
# Usage: deploy/ci-image.sh        Env: MDF_BUILD_DIR (host build with mdfctl)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="${MDF_BUILD_DIR:-$root/build}"
mdfctl="$build_dir/client/mdfctl"
image=localhost/mdf-serve:ci
name=mdf-serve-ci
grpc_port=${MDF_CI_GRPC_PORT:-50151}
metrics_port=${MDF_CI_METRICS_PORT:-59464}
drain_s=10

"$root/scripts/install-deps.sh" container tools

# podman settings for these machines: runc (crun fails on hybrid cgroups) and
# explicit ulimits (the hard nofile limit cannot be raised).
nofile=$(ulimit -Hn)
conf_dir=$(mktemp -d)
trap 'podman rm -f "$name" >/dev/null 2>&1 || true; rm -rf "$conf_dir"' EXIT
cat > "$conf_dir/containers.conf" <<CONF
[containers]
default_ulimits = ["nofile=${nofile}:${nofile}", "nproc=32768:32768"]
[engine]
runtime = "runc"
CONF
export CONTAINERS_CONF="$conf_dir/containers.conf"

# Base image: debootstrap once, reuse afterwards.
if ! podman image exists docker.io/library/debian:bookworm-slim; then
  mirror=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
  mirror=${mirror:-http://deb.debian.org/debian}
  rootfs=$(mktemp -d /var/tmp/mdf-rootfs.XXXX)
  echo "ci-image: debootstrap bookworm from $mirror"
  debootstrap --variant=minbase bookworm "$rootfs" "$mirror" >/dev/null
  rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
  tar -C "$rootfs" -c . | podman import - localhost/bookworm:base >/dev/null
  rm -rf "$rootfs"
  podman tag localhost/bookworm:base docker.io/library/debian:bookworm-slim
fi

echo "ci-image: building $image"
start=$(date +%s)
podman build --pull=never --format docker -f "$root/deploy/Dockerfile" -t "$image" "$root"
echo "ci-image: built in $(( $(date +%s) - start )) s; size $(podman image inspect "$image" --format '{{.Size}}' | awk '{printf "%.1f MB", $1/1e6}')"

# The image serves the bundled models/; a checkout without a bundled model
# mounts a generated untrained one so the container can still be checked.
mounts=()
if ! compgen -G "$root/models/*/*/model.safetensors" >/dev/null; then
  repo="$conf_dir/models"
  mkdir -p "$repo/untrained_reference/1"
  "$build_dir/model/mdf_model_tool" make-random --config reference --seed 1 \
    --out "$repo/untrained_reference/1/model.safetensors" >/dev/null
  chmod -R a+rX "$conf_dir"
  mounts=(-v "$repo:/opt/mdf/models:ro")
  echo "ci-image: no bundled model yet; mounting an untrained one"
fi

# The admin token reaches the server as a mounted file, as DEPLOY.md tells
# users to pass it (an environment variable or flag shows in `ps` and
# `podman inspect`).
mkdir -p "$conf_dir/secrets"
head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$conf_dir/secrets/admin.token"
chmod -R a+rX "$conf_dir/secrets"
podman rm -f "$name" >/dev/null 2>&1 || true
podman run -d --name "$name" "${mounts[@]}" \
  -p "127.0.0.1:${grpc_port}:50051" -p "127.0.0.1:${metrics_port}:9464" \
  -v "$conf_dir/secrets:/run/secrets:ro" \
  -e MDF_ADMIN_TOKEN_FILE=/run/secrets/admin.token \
  -e MDF_EXTRA_FLAGS="--drain_deadline_s=${drain_s}" "$image" >/dev/null

echo "ci-image: waiting for SERVING"
for i in $(seq 1 60); do
  if "$mdfctl" health --target="127.0.0.1:${grpc_port}" --timeout_ms=1000 >/dev/null 2>&1; then
    break
  fi
  if [[ $i == 60 ]]; then podman logs "$name"; echo "ci-image: never healthy"; exit 1; fi
  sleep 1
done
health=$(podman inspect "$name" --format '{{.State.Health.Status}}' 2>/dev/null || echo "n/a")
echo "ci-image: serving (container health: $health)"

"$mdfctl" info --target="127.0.0.1:${grpc_port}"
"$mdfctl" sample-actions --target="127.0.0.1:${grpc_port}" --steps=10
# MdfAdmin answers only with the admin token (the image listens on 0.0.0.0
# inside the container; the port is published on the host's loopback).
"$mdfctl" list-models --target="127.0.0.1:${grpc_port}" \
  --admin_token_file="$conf_dir/secrets/admin.token" >/dev/null
if "$mdfctl" list-models --target="127.0.0.1:${grpc_port}" >/dev/null 2>&1; then
  echo "ci-image: MdfAdmin answered without the admin token"; exit 1
fi
echo "ci-image: MdfAdmin needs its token"
metrics=$(curl -fsS "http://127.0.0.1:${metrics_port}/metrics")
echo "$metrics" | promtool check metrics >/dev/null 2>&1 || {
  echo "$metrics" | promtool check metrics || true
}
echo "$metrics" | grep -q '^mdf_request_duration_seconds_count' || {
  echo "ci-image: /metrics lacks mdf_request_duration_seconds"; exit 1; }
echo "ci-image: /metrics ok ($(echo "$metrics" | grep -c '^mdf_') mdf_ samples)"

# The robot side as the compose stack runs it: the sim image's closed-loop
# runner against the served container, one short episode over StreamControl.
if [[ "${MDF_CI_SIM_IMAGE:-1}" == 1 ]]; then
  sim_image=localhost/mdf-sim:ci
  start=$(date +%s)
  podman build --pull=never --format docker -f "$root/deploy/Dockerfile.sim" -t "$sim_image" "$root"
  echo "ci-image: sim image built in $(( $(date +%s) - start )) s; size $(podman image inspect "$sim_image" --format '{{.Size}}' | awk '{printf "%.1f MB", $1/1e6}')"
  podman run --rm --network host "$sim_image" --server="127.0.0.1:${grpc_port}" \
    --episodes=1 --seed=1000 --steps=5 | tee "$conf_dir/sim.out"
  grep -q '^success ' "$conf_dir/sim.out" || { echo "ci-image: sim-client printed no summary"; exit 1; }
  echo "ci-image: sim-client episode against the container ok"
fi

echo "ci-image: SIGTERM"
start=$(date +%s)
podman stop -t $((drain_s + 5)) "$name" >/dev/null
took=$(( $(date +%s) - start ))
code=$(podman inspect "$name" --format '{{.State.ExitCode}}')
podman logs "$name" 2>&1 | tail -5
if [[ "$code" != 0 || $took -gt $drain_s ]]; then
  echo "ci-image: stop took ${took}s with exit code $code (want 0 within ${drain_s}s)"
  exit 1
fi
echo "ci-image: stopped cleanly in ${took}s"
