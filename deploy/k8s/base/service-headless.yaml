# Headless Service: DNS returns every ready pod, so clients dialing
# dns:///mdf-server-headless:50051 with the round_robin policy spread
# requests per call (mdf_client --lb_policy=round_robin).
apiVersion: v1
kind: Service
metadata:
  name: mdf-server-headless
  labels:
    app.kubernetes.io/name: mdf-server
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: mdf-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
