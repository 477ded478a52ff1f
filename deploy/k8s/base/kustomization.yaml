# MDF Serve on Kubernetes: `kubectl apply -k deploy/k8s/base` (see DEPLOY.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: mdf-serve
    includeSelectors: false
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml
images:
  - name: mdf-serve
    newName: localhost/mdf-serve
    newTag: latest
