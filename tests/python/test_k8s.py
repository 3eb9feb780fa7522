"""The Kubernetes manifests in deploy/k8s: each validates (strictly: no unknown fields) against
the Kubernetes API schemas that the `kubernetes-validate` package ships (offline), and they
agree with the server: the probes name its health routes, the grace period outlasts the
preStop pause plus the drain timeout, the adapter rule names a metric the server exports, and
the kustomization lists every manifest but the adapter's rule (which goes into the adapter's own
configuration)."""

from __future__ import annotations

import copy
import re
import shutil
import subprocess

import kubernetes_validate
import pytest
import yaml
from conftest import ROOT

K8S = ROOT / "deploy" / "k8s"
# The oldest release still in common use, and the newest the package knows.
VERSIONS = ["1.29.0", "1.37.0"]


def manifests() -> dict[str, dict]:
    return {p.name: yaml.safe_load(p.read_text()) for p in sorted(K8S.glob("*.yaml")) if p.name != "kustomization.yaml"}


@pytest.mark.parametrize("version", VERSIONS)
def test_every_manifest_validates_strictly_against_the_kubernetes_schemas(version: str) -> None:
    adapter = yaml.safe_load((K8S / "prometheus-adapter" / "rules.yaml").read_text())
    for doc in [*manifests().values(), adapter]:
        kubernetes_validate.validate(doc, version, strict=True)


def test_the_validation_would_catch_a_mistake() -> None:
    doc = copy.deepcopy(manifests()["deployment.yaml"])
    doc["spec"]["template"]["spec"]["containers"][0]["readinessProbe"]["periodSecond"] = 2
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(doc, VERSIONS[-1], strict=True)
    doc = copy.deepcopy(manifests()["deployment.yaml"])
    doc["spec"]["replicas"] = "three"
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(doc, VERSIONS[-1], strict=True)


def test_the_manifests_agree_with_the_server_and_with_each_other() -> None:
    m = manifests()
    pod = m["deployment.yaml"]["spec"]["template"]["spec"]
    c = pod["containers"][0]
    routes = (ROOT / "src" / "api" / "mod.rs").read_text()
    for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
        assert f'"{c[probe]["httpGet"]["path"]}"' in routes, f"{probe} names a route the server does not have"
    drain = int(m["configmap.yaml"]["data"]["ZSG_SHUTDOWN_TIMEOUT_S"])
    pause = int(c["lifecycle"]["preStop"]["exec"]["command"][1])
    assert pod["terminationGracePeriodSeconds"] > pause + drain
    assert pod["securityContext"]["runAsNonRoot"] and c["securityContext"]["readOnlyRootFilesystem"]
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert f"USER {pod['securityContext']['runAsUser']}:" in dockerfile, "the pod runs as the image's user"
    adapter = yaml.safe_load((K8S / "prometheus-adapter" / "rules.yaml").read_text())
    rule = yaml.safe_load(adapter["data"]["config.yaml"])["rules"][0]
    metric = re.match(r"(\w+)\{", rule["seriesQuery"]).group(1)
    assert f'"{metric}"' in (ROOT / "src" / "metrics.rs").read_text(), f"the server exports no {metric}"
    hpa_metrics = [x["pods"]["metric"]["name"] for x in m["hpa.yaml"]["spec"]["metrics"] if x["type"] == "Pods"]
    assert hpa_metrics == [rule["name"]["as"]]
    listed = set(yaml.safe_load((K8S / "kustomization.yaml").read_text())["resources"])
    applied = {name for name in m if not name.endswith(".example.yaml")}
    assert listed == applied, listed ^ applied
    # The adapter's rule goes into the adapter's configuration, not into the app's namespace.
    assert not any("adapter" in r for r in listed), listed
    secret = m["secret.example.yaml"]["metadata"]["name"]
    assert {"secretRef": {"name": secret, "optional": True}} in c["envFrom"], "the key is optional: no Secret, open routes"
    settings = (ROOT / "src" / "config.rs").read_text() + (ROOT / "src" / "main.rs").read_text()
    for doc in m.values():
        for k in doc.get("data", {}):
            if k.startswith("ZSG_"):
                assert f'"{k}"' in settings, f"{k} is no setting of the server"


def test_the_compose_file_runs_the_image_as_the_dockerfile_builds_it() -> None:
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())["services"]["zsg"]
    assert compose["build"] == "." and compose["read_only"] is True
    assert any(v.endswith(":/var/lib/zsg") for v in compose["volumes"])
    assert "EXPOSE 8080" in (ROOT / "Dockerfile").read_text() and "8080:8080" in compose["ports"]


def test_the_fleet_store_is_started_and_named_alike_by_kubernetes_and_compose() -> None:
    m = manifests()
    pod = m["deployment.yaml"]["spec"]["template"]["spec"]
    env = {e["name"]: e for e in pod["containers"][0]["env"]}
    secret = m["postgres-secret.example.yaml"]
    ref = env["ZSG_DATABASE_URL"]["valueFrom"]["secretKeyRef"]
    assert (ref["name"], ref["key"] in secret["stringData"]) == (secret["metadata"]["name"], True)
    db = m["postgres-statefulset.yaml"]
    service = m["postgres-service.yaml"]
    url = secret["stringData"]["ZSG_DATABASE_URL"]
    host, port = re.match(r"postgres://[^@]+@([^:/]+):(\d+)/", url).groups()
    assert (host, int(port)) == (service["metadata"]["name"], service["spec"]["ports"][0]["port"]), url
    assert db["spec"]["serviceName"] == service["metadata"]["name"] and db["spec"]["volumeClaimTemplates"], "a volume outlives the pod"
    pw = {e["name"]: e for e in db["spec"]["template"]["spec"]["containers"][0]["env"]}["POSTGRES_PASSWORD"]
    assert pw["valueFrom"]["secretKeyRef"]["name"] == secret["metadata"]["name"], "the password comes from the Secret"
    assert '"ZSG_DATABASE_URL"' in (ROOT / "src" / "config.rs").read_text()
    fleet = yaml.safe_load((ROOT / "deploy" / "compose" / "fleet.yaml").read_text())["services"]
    assert fleet["zsg"]["deploy"]["replicas"] == 3 and "@postgres:5432/" in fleet["zsg"]["environment"]["ZSG_DATABASE_URL"]
    assert any(v.endswith(":/var/lib/postgresql/data") for v in fleet["postgres"]["volumes"])


def test_the_fleet_balancer_configuration_is_one_haproxy_accepts() -> None:
    haproxy = shutil.which("haproxy") or "/usr/sbin/haproxy"
    cfg = ROOT / "deploy" / "compose" / "haproxy.cfg"
    out = subprocess.run([haproxy, "-c", "-f", str(cfg)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "option httpchk GET /readyz" in cfg.read_text()
