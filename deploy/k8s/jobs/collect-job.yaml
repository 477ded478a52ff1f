# 10 shards x 60 expert episodes = 600 demonstrations, seeds 0..599 (each
# shard a disjoint seed range, so the union equals one 600-episode run).
apiVersion: batch/v1
kind: Job
metadata:
  name: mdf-collect
  labels:
    app.kubernetes.io/name: mdf-collect
spec:
  completionMode: Indexed
  completions: 10
  parallelism: 5
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mdf-collect
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: collect
          image: mdf-sim
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec mdf_sim collect --workers=2 --episodes=60
              --seed=$((JOB_COMPLETION_INDEX * 60))
              --out=/data/demos/shard-${JOB_COMPLETION_INDEX}.h5
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mdf-data
