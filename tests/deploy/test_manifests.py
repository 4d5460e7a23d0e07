"""deploy/: every Kubernetes object valid against the Kubernetes schema (kubernetes-validate,
strict: no unknown fields), the pieces the deployment needs are there, and the router's routing
in Kubernetes is deploy/nginx.conf's."""

from __future__ import annotations

import re
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
K8S_VERSION = "1.30.0"
DOCS = [d for d in yaml.safe_load_all((ROOT / "deploy" / "kubernetes.yaml").read_text()) if d]


@pytest.mark.parametrize("doc", DOCS, ids=[f"{d['kind']}/{d['metadata']['name']}" for d in DOCS])
def test_every_object_is_valid_kubernetes(doc):
    kubernetes_validate.validate(doc, K8S_VERSION, strict=True)


def test_the_deployment_has_what_running_it_needs():
    kinds = {(d["kind"], d["metadata"]["name"]) for d in DOCS}
    assert {("Deployment", "sattn"), ("Deployment", "sattn-gpu"), ("Service", "sattn-replicas"),
            ("HorizontalPodAutoscaler", "sattn"), ("PodDisruptionBudget", "sattn"),
            ("ConfigMap", "sattn-settings"), ("ConfigMap", "sattn-router"),
            ("Deployment", "sattn-router"), ("Service", "sattn")} <= kinds
    by = {(d["kind"], d["metadata"]["name"]): d for d in DOCS}
    pod = by[("Deployment", "sattn")]["spec"]["template"]["spec"]
    c = pod["containers"][0]
    assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert c["livenessProbe"]["httpGet"]["path"] == "/livez"
    assert c["lifecycle"]["preStop"] and c["resources"]["requests"]
    settings = by[("ConfigMap", "sattn-settings")]["data"]
    # the pod may take as long as the server's own shutdown watchdog, and the preStop before it
    pre = int(c["lifecycle"]["preStop"]["exec"]["command"][-1])
    watchdog = float(settings["SATTN_DRAIN_DELAY_S"]) + 2 * float(settings["SATTN_GRACE_S"]) + 5
    assert pod["terminationGracePeriodSeconds"] >= pre + watchdog
    gpu = by[("Deployment", "sattn-gpu")]["spec"]["template"]["spec"]["containers"][0]
    assert gpu["resources"]["limits"]["nvidia.com/gpu"] == 1
    from sattn.service.settings import Settings

    for key in settings:  # every setting there is one the server knows
        assert key.removeprefix("SATTN_").lower() in Settings.model_fields, key


def _routing(conf: str) -> list[str]:
    """The maps and locations of an nginx.conf, whitespace-normalised (what decides routing)."""
    conf = re.sub(r"#.*", "", conf)
    blocks = re.findall(r"(map [^{]+\{[^}]*\}|location / \{[^}]*\}|hash [^;]+;)", conf)
    return [" ".join(b.split()) for b in blocks]


def test_the_router_in_kubernetes_routes_as_deploy_nginx_conf():
    router = next(d for d in DOCS if d["kind"] == "ConfigMap"
                  and d["metadata"]["name"] == "sattn-router")["data"]["nginx.conf"]
    mine = _routing((ROOT / "deploy" / "nginx.conf").read_text())
    assert len(mine) == 6 and _routing(router) == mine
