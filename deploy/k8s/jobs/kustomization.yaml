# Work that outgrows one machine, sharded by Kubernetes Indexed Jobs:
#   kubectl apply -k deploy/k8s/jobs
# collect: demonstration collection, one HDF5 shard per index on the mdf-data
#          volume (the trainer reads the shards together, DEPLOY.md).
# eval:    closed-loop evaluation against the served model, one JSON report
#          per index; merge with scripts/merge_eval_reports.py.
# train-job.yaml (data-parallel training on the collected shards) is not
# listed: it is applied on its own once collect is complete (DEPLOY.md §4).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: mdf-serve
    includeSelectors: false
resources:
  - pvc.yaml
  - collect-job.yaml
  - eval-job.yaml
images:
  - name: mdf-sim
    newName: localhost/mdf-sim
    newTag: latest
