# Regular ClusterIP Service: one virtual IP, connection-level balancing.
# Long-lived gRPC connections stick to one pod; prefer the headless Service
# with client-side round_robin for robot fleets (DEPLOY.md).
apiVersion: v1
kind: Service
metadata:
  name: mdf-server
  labels:
    app.kubernetes.io/name: mdf-server
spec:
  selector:
    app.kubernetes.io/name: mdf-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
