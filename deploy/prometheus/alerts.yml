# Alerts for MDF Serve. The control period is 100 ms (10 Hz policy rate); edit
# `0.1` below if your robot runs faster.
groups:
  - name: mdf-serve
    rules:
      - alert: MdfActionLatencyAboveControlPeriod
        expr: |
          histogram_quantile(0.99,
            sum by (le, rpc) (rate(mdf_request_duration_seconds_bucket{rpc="SampleActions",code="OK"}[5m])))
          > 0.1
        for: 5m
        labels:
          severity: page
        annotations:
          summary: "SampleActions p99 {{ $value | humanizeDuration }} exceeds the 100 ms control period"
      - alert: MdfLateChunks
        expr: |
          sum(rate(mdf_late_chunks_total[5m])) / clamp_min(sum(rate(mdf_chunks_total[5m])), 1e-9)
          > 0.001
        for: 5m
        labels:
          severity: page
        annotations:
          summary: "{{ $value | humanizePercentage }} of StreamControl chunks arrive after their control period"
      - alert: MdfErrorRatioHigh
        expr: |
          sum(rate(mdf_request_duration_seconds_count{code!="OK"}[5m]))
          / clamp_min(sum(rate(mdf_request_duration_seconds_count[5m])), 1e-9)
          > 0.05
        for: 5m
        labels:
          severity: ticket
        annotations:
          summary: "{{ $value | humanizePercentage }} of MDF RPCs fail"
      - alert: MdfNoReadyServer
        expr: sum(up{job="mdf-server"}) == 0 or absent(mdf_model_info)
        for: 1m
        labels:
          severity: page
        annotations:
          summary: "No MDF server is up with a loaded model"
      - alert: MdfModelReloadFailing
        expr: max by (model) (mdf_model_load_failing) > 0
        for: 1m
        labels:
          severity: ticket
        annotations:
          summary: "The newest version of model {{ $labels.model }} fails to load; the previous version keeps serving"
