# Data-parallel MDF training: 2 ranks (an Indexed Job, rank = completion
# index) on the mdf-train image (deploy/Dockerfile.train), reading the
# collected shards and writing the model to the mdf-data volume. Applied on
# its own once mdf-collect is complete (not part of the kustomization, which
# would start it beside the collection):
#   kubectl apply -f deploy/k8s/jobs/train-job.yaml
# Rendezvous: rank 0 hosts the store on port 29500; pod i of an Indexed Job
# is named mdf-train-<i>, and the headless Service mdf-train (the pods'
# subdomain) gives it the stable DNS name mdf-train-0.mdf-train.
# More ranks: set completions, parallelism and WORLD_SIZE to the same N
# (deploy/check_manifests.py checks they agree). A rank that fails makes the
# others fail within --dist_timeout_s; the pods restart and every rank
# resumes from the last checkpoint on the shared volume (--resume).
apiVersion: v1
kind: Service
metadata:
  name: mdf-train
  labels:
    app.kubernetes.io/name: mdf-train
spec:
  clusterIP: None
  # Ranks resolve rank 0 while they all start, before any is Ready.
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: mdf-train
  ports:
    - name: rendezvous
      port: 29500
      targetPort: rendezvous
---
apiVersion: batch/v1
kind: Job
metadata:
  name: mdf-train
  labels:
    app.kubernetes.io/name: mdf-train
spec:
  completionMode: Indexed
  completions: 2
  # Every rank must run at once: the ranks wait for each other each step.
  parallelism: 2
  backoffLimit: 6
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mdf-train
    spec:
      subdomain: mdf-train
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: train
          image: localhost/mdf-train:latest
          command: ["/bin/sh", "-c"]
          # Stage 2 on mdf-collect's 10 shards and the stage-1 file in
          # /data/runs/ae.safetensors (an `mdf_train ae` run takes the same
          # environment). A step is the union of the ranks' batches: 2 x 64
          # windows here.
          args:
            - >-
              data=; for i in 0 1 2 3 4 5 6 7 8 9; do data="$data${data:+,}/data/demos/shard-$i.h5"; done;
              mkdir -p /data/runs && exec mdf_train mdf --data="$data"
              --ae=/data/runs/ae.safetensors
              --out=/data/runs/model.safetensors
              --steps=20000 --batch_size=64 --d_model=256 --num_layers=4
              --checkpoint_every=500 --resume --seed=1
              --threads=4 --dist_timeout_s=600 --progress=false
          env:
            - name: WORLD_SIZE
              value: "2"
            - name: RANK
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: MASTER_ADDR
              value: mdf-train-0.mdf-train
            - name: MASTER_PORT
              value: "29500"
          ports:
            - name: rendezvous
              containerPort: 29500
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
            limits:
              cpu: "4"
              memory: 8Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mdf-data
