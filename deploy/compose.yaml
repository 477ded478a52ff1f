# MDF Serve with monitoring: server, Prometheus (scrape + alerts), Grafana
# (provisioned data source + dashboard). `docker compose -f deploy/compose.yaml
# up --build` or `podman-compose`; see DEPLOY.md.
name: mdf-serve
services:
  mdf-server:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: localhost/mdf-serve:latest
    ports:
      - "127.0.0.1:50051:50051"   # gRPC
      - "127.0.0.1:9464:9464"     # /metrics
    environment:
      MDF_LOG_LEVEL: info
      MDF_EXTRA_FLAGS: "--drain_deadline_s=10"
    stop_grace_period: 15s       # > drain deadline
    ulimits:
      nofile: 20000
    restart: unless-stopped

  prometheus:
    image: docker.io/prom/prometheus:v2.42.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=7d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
    ports:
      - "127.0.0.1:9090:9090"
    depends_on: [mdf-server]

  grafana:
    image: docker.io/grafana/grafana:9.5.2
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/mdf-serve.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "127.0.0.1:3000:3000"
    depends_on: [prometheus]

  # Closed-loop episodes against the server (the robot side), repeated so the
  # dashboard has traffic; reports land in the sim-reports volume.
  sim-client:
    build:
      context: ..
      dockerfile: deploy/Dockerfile.sim
    image: localhost/mdf-sim:latest
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        i=0; while true; do
        mdf_sim_client --server=mdf-server:50051 --episodes=5 --seed=$$((1000 + 5 * i))
        --report=/data/report-$$i.json || sleep 5; i=$$((i + 1)); done
    volumes:
      - sim-reports:/data
    depends_on: [mdf-server]
    restart: unless-stopped

volumes:
  sim-reports: {}
