# Shared by the eval scripts: start/stop an mdf_server on one model of the
# bundled repository (models/). Source it; needs $root, $build, $port, $out.
server_pid=""
stop_server() {
  if [[ -n "$server_pid" ]]; then
    kill -TERM "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
    server_pid=""
  fi
}
trap stop_server EXIT

serve() {  # serve MODEL_NAME: starts mdf_server and waits until SERVING
  stop_server
  "$build/server/mdf_server" --model_repository="$root/models" \
    --model_name="$1" --grpc_address="127.0.0.1:$port" \
    --metrics_address="127.0.0.1:$((port + 1000))" \
    >"$out/server_$1.log" 2>&1 &
  server_pid=$!
  for _ in $(seq 1 120); do
    if "$build/client/mdfctl" health --target="127.0.0.1:$port" \
      --timeout_ms=500 >/dev/null 2>&1; then return 0; fi
    sleep 0.5
  done
  cat "$out/server_$1.log"
  echo "eval: server for $1 not SERVING" >&2
  exit 1
}
