#!/usr/bin/python3
"""Structural checks for the Kubernetes manifests under deploy/k8s/.

Catches what yamllint cannot: missing required fields, probes pointing at
ports the container does not expose, Services and PDBs/HPAs whose selectors or
targets match nothing, kustomization resources that do not exist, and
data-parallel training Jobs whose ranks could not meet (rank count, rank
index, rendezvous Service and address). Manifests in a kustomize folder that
its kustomization does not list (applied on their own with kubectl apply -f)
are checked too, against the folder's objects. Exits 1 with one line per
problem. Uses only python3-yaml (Debian).
"""
import pathlib
import sys

import yaml

REQUIRED = {
    "Deployment": ["spec.selector.matchLabels", "spec.template.metadata.labels",
                   "spec.template.spec.containers"],
    "Service": ["spec.selector", "spec.ports"],
    "HorizontalPodAutoscaler": ["spec.scaleTargetRef.name", "spec.minReplicas",
                                "spec.maxReplicas", "spec.metrics"],
    "PodDisruptionBudget": ["spec.selector.matchLabels"],
    "ConfigMap": ["data"],
    "Job": ["spec.template.spec.containers", "spec.template.spec.restartPolicy"],
}


def get(obj, dotted):
    for key in dotted.split("."):
        if not isinstance(obj, dict) or key not in obj:
            return None
        obj = obj[key]
    return obj


def pod_specs(doc):
    if doc["kind"] in ("Deployment", "Job"):
        yield doc["metadata"]["name"], doc["spec"]["template"]


def check_dir(directory, problems):
    kustomization = directory / "kustomization.yaml"
    docs = []
    listed = set()
    if kustomization.exists():
        kust = yaml.safe_load(kustomization.read_text())
        for res in kust.get("resources", []):
            path = directory / res
            if not path.exists():
                problems.append(f"{kustomization}: resource {res} does not exist")
                continue
            listed.add(path.resolve())
            docs += [(path, d) for d in yaml.safe_load_all(path.read_text()) if d]
    # The rest (all of them without a kustomization): standalone manifests.
    for path in sorted(directory.glob("*.yaml")):
        if path == kustomization or path.resolve() in listed:
            continue
        docs += [(path, d) for d in yaml.safe_load_all(path.read_text()) if d]

    for path, doc in docs:
        for field in ("apiVersion", "kind", "metadata.name"):
            if get(doc, field) is None:
                problems.append(f"{path}: missing {field}")
        for field in REQUIRED.get(doc.get("kind"), []):
            if get(doc, field) in (None, [], {}):
                problems.append(f"{path}: {doc['kind']} missing {field}")

    workloads = {}
    configmaps = {d["metadata"]["name"] for _, d in docs if d["kind"] == "ConfigMap"}
    claims = {d["metadata"]["name"] for _, d in docs if d["kind"] == "PersistentVolumeClaim"}
    for path, doc in docs:
        for name, template in pod_specs(doc):
            labels = get(template, "metadata.labels") or {}
            selector = get(doc, "spec.selector.matchLabels")
            if selector and any(labels.get(k) != v for k, v in selector.items()):
                problems.append(f"{path}: selector {selector} does not match pod labels {labels}")
            workloads[name] = (doc["kind"], labels)
            spec = template["spec"]
            volumes = {v["name"]: v for v in spec.get("volumes", [])}
            for c in spec["containers"]:
                ports = {p["containerPort"]: p.get("name") for p in c.get("ports", [])}
                names = {n for n in ports.values() if n}
                for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
                    p = c.get(probe)
                    if not p:
                        continue
                    kind = next(k for k in ("grpc", "httpGet", "tcpSocket", "exec") if k in p)
                    port = p[kind].get("port") if kind != "exec" else None
                    if port is not None and port not in ports and port not in names:
                        problems.append(f"{path}: {c['name']} {probe} port {port} is not a container port")
                for m in c.get("volumeMounts", []):
                    if m["name"] not in volumes:
                        problems.append(f"{path}: mount {m['name']} has no volume")
                if doc["kind"] == "Deployment":
                    for probe in ("readinessProbe", "livenessProbe"):
                        if probe not in c:
                            problems.append(f"{path}: {c['name']} has no {probe}")
                    if "resources" not in c or "limits" not in c["resources"]:
                        problems.append(f"{path}: {c['name']} lacks resource requests/limits")
            for v in volumes.values():
                cm = get(v, "configMap.name")
                if cm and cm not in configmaps:
                    problems.append(f"{path}: volume {v['name']} uses missing ConfigMap {cm}")
                claim = get(v, "persistentVolumeClaim.claimName")
                if claim and claim not in claims:
                    problems.append(f"{path}: volume {v['name']} uses missing PVC {claim}")
            grace = get(template, "spec.terminationGracePeriodSeconds")
            if doc["kind"] == "Deployment" and grace is None:
                problems.append(f"{path}: no terminationGracePeriodSeconds")

    # mdf_server binds loopback by default: the server's flags must name the
    # container-wide addresses, on the ports the containers declare.
    for path, doc in docs:
        flags = (doc.get("data") or {}).get("mdf_server.flags") if doc["kind"] == "ConfigMap" else None
        if flags is None:
            continue
        lines = {line.strip() for line in flags.splitlines()}
        for flag, port in (("grpc_address", 50051), ("metrics_address", 9464)):
            if f"--{flag}=0.0.0.0:{port}" not in lines:
                problems.append(f"{path}: mdf_server.flags lacks --{flag}=0.0.0.0:{port} "
                                "(the server binds 127.0.0.1 by default)")

    check_rendezvous(docs, problems)

    deployments = {n: l for n, (k, l) in workloads.items() if k == "Deployment"}
    container_ports = set()
    for _, doc in docs:
        for _, template in pod_specs(doc):
            for c in template["spec"]["containers"]:
                for p in c.get("ports", []):
                    container_ports.add(p.get("name"))
                    container_ports.add(p["containerPort"])
    for path, doc in docs:
        kind = doc["kind"]
        if kind in ("Service", "PodDisruptionBudget"):
            selector = get(doc, "spec.selector") if kind == "Service" else get(doc, "spec.selector.matchLabels")
            # A Service may front Job pods (a training Job's rendezvous).
            targets = workloads.values() if kind == "Service" else (
                (k, l) for k, l in workloads.values() if k == "Deployment")
            if selector and not any(all(l.get(k) == v for k, v in selector.items())
                                    for _, l in targets):
                problems.append(f"{path}: {kind} selector {selector} matches no "
                                f"{'Deployment or Job' if kind == 'Service' else 'Deployment'}")
            if kind == "Service":
                for p in doc["spec"]["ports"]:
                    if p.get("targetPort", p["port"]) not in container_ports:
                        problems.append(f"{path}: targetPort {p.get('targetPort')} is no container port")
        if kind == "HorizontalPodAutoscaler":
            target = get(doc, "spec.scaleTargetRef.name")
            if target not in deployments:
                problems.append(f"{path}: HPA targets missing Deployment {target}")
    return len(docs)


def env_of(container):
    return {e["name"]: e for e in container.get("env", [])}


def check_rendezvous(docs, problems):
    """A Job whose containers set WORLD_SIZE is a data-parallel training run
    (mdf_train, PyTorch's launch variables): its ranks only meet if there is
    one pod per rank, all at once, each with its own RANK, and rank 0 has a
    stable name on a headless Service."""
    services = {d["metadata"]["name"]: d for _, d in docs if d["kind"] == "Service"}
    for path, doc in docs:
        if doc["kind"] != "Job":
            continue
        spec, template = doc["spec"], doc["spec"]["template"]
        for c in template["spec"]["containers"]:
            env = env_of(c)
            if "WORLD_SIZE" not in env:
                continue
            where = f"{path}: {doc['metadata']['name']}/{c['name']}"
            try:
                world = int(env["WORLD_SIZE"].get("value", ""))
            except ValueError:
                problems.append(f"{where}: WORLD_SIZE must be a literal integer")
                continue
            if spec.get("completionMode") != "Indexed":
                problems.append(f"{where}: a data-parallel Job needs completionMode: Indexed "
                                "(the completion index is the rank)")
            for field in ("completions", "parallelism"):
                if spec.get(field) != world:
                    problems.append(f"{where}: spec.{field} is {spec.get(field)}, WORLD_SIZE is "
                                    f"{world} (every rank must run at once)")
            rank = get(env.get("RANK", {}), "valueFrom.fieldRef.fieldPath") or ""
            if "job-completion-index" not in rank:
                problems.append(f"{where}: RANK must come from the completion index "
                                "(fieldRef metadata.annotations['batch.kubernetes.io/job-completion-index'])")
            sub = get(template, "spec.subdomain")
            svc = services.get(sub)
            if svc is None or get(svc, "spec.clusterIP") != "None":
                problems.append(f"{where}: spec.template.spec.subdomain must name a headless "
                                f"Service (clusterIP: None) in the same folder, got {sub}")
            else:
                labels = get(template, "metadata.labels") or {}
                if any(labels.get(k) != v for k, v in (get(svc, "spec.selector") or {}).items()):
                    problems.append(f"{where}: Service {sub} does not select the Job's pods")
                ports = {p.get("port") for p in svc["spec"].get("ports", [])}
                master_port = env.get("MASTER_PORT", {}).get("value")
                if master_port is None or int(master_port) not in ports:
                    problems.append(f"{where}: MASTER_PORT {master_port} is not a port of Service {sub}")
            master = env.get("MASTER_ADDR", {}).get("value", "")
            expected = f"{doc['metadata']['name']}-0.{sub}"
            if master != expected and not master.startswith(expected + "."):
                problems.append(f"{where}: MASTER_ADDR is '{master}', rank 0's pod is {expected}")


def main():
    root = pathlib.Path(__file__).resolve().parent / "k8s"
    problems = []
    counts = {d.name: check_dir(d, problems) for d in sorted(root.iterdir()) if d.is_dir()}
    for p in problems:
        print(p)
    print(f"check_manifests: {counts} objects, {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
