# Prometheus for the MDF Serve compose stack (deploy/compose.yaml).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - alerts.yml  # relative to this file

scrape_configs:
  - job_name: mdf-server
    metrics_path: /metrics
    static_configs:
      - targets: ["mdf-server:9464"]
