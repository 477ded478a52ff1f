apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: mdf-server
  labels:
    app.kubernetes.io/name: mdf-server
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: mdf-server
