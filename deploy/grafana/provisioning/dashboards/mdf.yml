apiVersion: 1
providers:
  - name: mdf
    folder: MDF Serve
    type: file
    options:
      path: /var/lib/grafana/dashboards
