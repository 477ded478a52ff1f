#!/usr/bin/env bash
# Static checks of everything under deploy/: yamllint on every YAML file,
# promtool on the Prometheus config and alert rules, the Grafana dashboard JSON
# parses and only queries mdf_ metrics, and the Kubernetes structural check.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here"
"$here/../scripts/install-deps.sh" tools >/dev/null

mapfile -t yamls < <(find . -name '*.yaml' -o -name '*.yml' | sort)
yamllint -c "$here/yamllint.yaml" "${yamls[@]}"
echo "check-config: yamllint ok (${#yamls[@]} files)"
promtool check config prometheus/prometheus.yml
promtool check rules prometheus/alerts.yml
/usr/bin/python3 - <<'PY'
import json, re, sys
d = json.load(open("grafana/dashboards/mdf-serve.json"))
exprs = [t["expr"] for p in d["panels"] for t in p["targets"]]
bad = [e for e in exprs if not re.search(r"\bmdf_[a-z_]+", e)]
if bad:
    sys.exit(f"dashboard queries without mdf_ metrics: {bad}")
print(f"check-config: dashboard ok ({len(d['panels'])} panels, {len(exprs)} queries)")
PY
/usr/bin/python3 "$here/check_manifests.py"
