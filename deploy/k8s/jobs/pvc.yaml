# Shared storage for dataset shards and evaluation reports.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mdf-data
  labels:
    app.kubernetes.io/name: mdf-data
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
