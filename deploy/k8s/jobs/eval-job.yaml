# 5 shards x 10 episodes = the 50 held-out evaluation seeds 1000..1049,
# against the mdf-server Service of deploy/k8s/base.
apiVersion: batch/v1
kind: Job
metadata:
  name: mdf-eval
  labels:
    app.kubernetes.io/name: mdf-eval
spec:
  completionMode: Indexed
  completions: 5
  parallelism: 5
  backoffLimitPerIndex: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mdf-eval
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: eval
          image: mdf-sim
          command: ["/bin/sh", "-c"]
          args:
            - >-
              mkdir -p /data/eval && exec mdf_sim_client
              --server=dns:///mdf-server-headless:50051 --lb_policy=round_robin --episodes=10
              --seed=$((1000 + JOB_COMPLETION_INDEX * 10))
              --report=/data/eval/report-${JOB_COMPLETION_INDEX}.json
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "1"
              memory: 1Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mdf-data
