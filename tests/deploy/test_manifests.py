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
    """The maps, locations and body limits of an nginx.conf, whitespace-normalised (what decides
    routing, and what a call may carry)."""
    conf = re.sub(r"#.*", "", conf)
    blocks = re.findall(r"(map [^{]+\{[^}]*\}|location [/@]\w* \{[^}]*\}|hash [^;]+;"
                        r"|client_max_body_size [^;]+;|error_page [^;]+;)", conf)
    return [" ".join(b.split()) for b in blocks]


def test_the_router_in_kubernetes_routes_as_deploy_nginx_conf():
    router = next(d for d in DOCS if d["kind"] == "ConfigMap"
                  and d["metadata"]["name"] == "sattn-router")["data"]["nginx.conf"]
    mine = _routing((ROOT / "deploy" / "nginx.conf").read_text())
    assert len(mine) == 14 and _routing(router) == mine


def _selects(selector: dict[str, str], labels: dict[str, str]) -> bool:
    return all(labels.get(k) == v for k, v in selector.items())


def test_each_deployment_owns_its_own_pods_and_both_serve():
    """The CPU Deployment's selector (which its autoscaler averages over) takes none of the GPU
    pods; the headless service and the disruption budget take both; both wait on a startup
    probe before liveness counts."""
    by = {(d["kind"], d["metadata"]["name"]): d for d in DOCS}
    cpu, gpu = by[("Deployment", "sattn")], by[("Deployment", "sattn-gpu")]
    cpu_labels = cpu["spec"]["template"]["metadata"]["labels"]
    gpu_labels = gpu["spec"]["template"]["metadata"]["labels"]
    assert _selects(cpu["spec"]["selector"]["matchLabels"], cpu_labels)
    assert not _selects(cpu["spec"]["selector"]["matchLabels"], gpu_labels)
    assert _selects(gpu["spec"]["selector"]["matchLabels"], gpu_labels)
    for selector in (by[("Service", "sattn-replicas")]["spec"]["selector"],
                     by[("PodDisruptionBudget", "sattn")]["spec"]["selector"]["matchLabels"]):
        assert _selects(selector, cpu_labels) and _selects(selector, gpu_labels)
    for d in (cpu, gpu):
        c = d["spec"]["template"]["spec"]["containers"][0]
        assert c["startupProbe"]["httpGet"]["path"] == "/readyz"


def test_compose_gives_every_upstream_of_nginx_conf_a_fixed_address():
    """nginx resolves its upstreams once: each replica it names is a compose service with a
    fixed address on the router's network, and the router waits for them to be healthy."""
    compose = yaml.safe_load((ROOT / "deploy" / "docker-compose.yml").read_text())
    services = compose["services"]
    names = set(re.findall(r"server (sattn-\d+):\d+",
                           re.sub(r"#.*", "", (ROOT / "deploy" / "nginx.conf").read_text())))
    assert names == {"sattn-0", "sattn-1", "sattn-2"}
    addresses = [services[n]["networks"]["sattn"]["ipv4_address"] for n in sorted(names)]
    assert len(set(addresses)) == len(names)
    router = services["router"]
    assert "sattn" in router["networks"]
    assert all(router["depends_on"][n]["condition"] == "service_healthy" for n in names)
