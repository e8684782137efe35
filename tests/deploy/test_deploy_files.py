"""The deployment files, checked without a container runtime or a cluster (there is none
on the development machine): Kubernetes manifests against the API schemas bundled with
kubernetes-validate (offline, strict), deploy/compose.yaml against the Compose
specification's JSON schema vendored in check-jsonschema, and every ``cellsvc ...``
command in the manifests, the compose file and the systemd units parsed by the real CLI
parser, so a renamed flag breaks this test and not a production start."""

from __future__ import annotations

import configparser
import copy
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml

from cellsvc.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
K8S_VERSION = "1.30.0"
CHECK_JSONSCHEMA = Path(sys.executable).parent / "check-jsonschema"


def _k8s_docs() -> list[tuple[str, dict[str, Any]]]:
    out = []
    for f in sorted((DEPLOY / "k8s").glob("*.yaml")):
        out += [(f.name, d) for d in yaml.safe_load_all(f.read_text()) if d]
    return out


def _commands(docs: list[tuple[str, dict[str, Any]]]) -> list[list[str]]:
    cmds = []
    for _, d in docs:
        spec = d.get("spec", {})
        pod = spec.get("template", {}).get("spec", {})
        for c in pod.get("containers", []) + pod.get("initContainers", []):
            if c["command"][0] == "cellsvc":
                cmds.append(c["command"])
    return cmds


def _parses(argv: list[str]) -> None:
    assert argv[0] == "cellsvc", argv
    build_parser().parse_args(argv[1:])  # SystemExit(2) on an unknown flag


def test_kubernetes_manifests_validate_offline_and_strict() -> None:
    docs = _k8s_docs()
    kinds = {(d["kind"], d["metadata"]["name"]) for _, d in docs}
    assert {("Deployment", "cellsvc-api"), ("Service", "cellsvc-api"),
            ("Deployment", "cellsvc-worker"), ("Job", "cellsvc-migrate-0-1-0"),
            ("HorizontalPodAutoscaler", "cellsvc-worker"),
            ("ScaledObject", "cellsvc-worker")} <= kinds
    for _, d in docs:
        if d["apiVersion"].startswith("keda.sh/"):
            continue  # a CRD: no bundled schema; checked below
        kubernetes_validate.validate(d, K8S_VERSION, strict=True)
    # The validator does catch mistakes (so the loop above is a real check).
    api = next(d for _, d in docs if d["kind"] == "Deployment"
               and d["metadata"]["name"] == "cellsvc-api")
    bad = copy.deepcopy(api)
    bad["spec"]["replicas"] = "two"
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(bad, K8S_VERSION, strict=True)
    bad = copy.deepcopy(api)
    bad["spec"]["template"]["spec"]["containers"][0]["readinessProbe"]["httpGett"] = {}
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(bad, K8S_VERSION, strict=True)


def test_kubernetes_wiring_probes_and_scaler() -> None:
    docs = dict(((d["kind"], d["metadata"]["name"]), d) for _, d in _k8s_docs())
    api = docs[("Deployment", "cellsvc-api")]["spec"]["template"]
    c = api["spec"]["containers"][0]
    assert c["readinessProbe"]["httpGet"]["path"] == "/healthz"
    # a DB outage must not restart the API: liveness is the event loop's own /livez
    assert c["livenessProbe"]["httpGet"]["path"] == "/livez"
    svc = docs[("Service", "cellsvc-api")]["spec"]
    assert svc["selector"].items() <= api["metadata"]["labels"].items()
    worker = docs[("Deployment", "cellsvc-worker")]
    assert worker["spec"]["template"]["spec"]["terminationGracePeriodSeconds"] > 60
    hpa = docs[("HorizontalPodAutoscaler", "cellsvc-worker")]["spec"]
    assert hpa["scaleTargetRef"]["name"] == "cellsvc-worker"
    so = docs[("ScaledObject", "cellsvc-worker")]["spec"]
    assert so["scaleTargetRef"]["name"] == "cellsvc-worker"
    trig = so["triggers"][0]  # the database is the one source of the queue depth
    assert trig["type"] == "postgresql" and "state = 'queued'" in trig["metadata"]["query"]
    for argv in _commands(list(((k[0], d) for k, d in docs.items()))):
        _parses(argv)


def test_queue_depth_series_the_scalers_use_is_exported(tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    import tests.service.qhandlers  # noqa: F401 - registers the 'echo' job type used below
    from cellsvc.api.app import create_app
    from cellsvc.settings import Settings
    from cellsvc.store import repo
    from cellsvc.store.migrate import upgrade

    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade(url)
    app = create_app(Settings(database_url=url, load_app_handlers=False,
                              metrics_token="scraper-token-0123456789"))
    with app.state.queue.session() as s:
        tok = repo.create_token(s, "w", ["submit"])["token"]
    with TestClient(app) as c:
        assert c.post("/v1/jobs", json={"type": "echo"},
                      headers={"Authorization": f"Bearer {tok}"}).status_code == 201
        m = c.get("/metrics", headers={"Authorization": "Bearer scraper-token-0123456789"})
        assert 'cellsvc_jobs{state="queued",type="echo"} 1' in m.text
        assert "cellsvc_queue_depth 1" in m.text
    app.state.queue.engine.dispose()


def _compose_check(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(CHECK_JSONSCHEMA), "--builtin-schema", "vendor.compose-spec",
                           str(path)], capture_output=True, text=True, timeout=120)


def test_compose_file_validates_against_the_compose_spec(tmp_path: Path) -> None:
    r = _compose_check(DEPLOY / "compose.yaml")
    assert r.returncode == 0, r.stdout + r.stderr
    doc = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    svc = doc["services"]
    assert {"db", "migrate", "api", "worker"} <= set(svc)
    assert svc["api"]["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    assert svc["migrate"]["depends_on"]["db"]["condition"] == "service_healthy"
    for name in ("migrate", "api", "worker"):
        _parses(svc[name]["command"])
        assert "CELLSVC_DATABASE_URL" in svc[name]["environment"]
    # ... and the schema check can fail:
    bad = copy.deepcopy(doc)
    bad["services"]["worker"]["comand"] = bad["services"]["worker"].pop("command")  # typo
    bad["services"]["api"]["depends_on"]["migrate"]["condition"] = "service_finished"
    p = tmp_path / "compose.yaml"
    p.write_text(yaml.safe_dump(bad))
    assert _compose_check(p).returncode != 0


def test_dockerfile_installs_the_wheel_not_a_checkout() -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    assert "pip wheel" in text and "cellsvc-*.whl" in text
    assert "pip install -e" not in text and "USER" in text


def test_systemd_units_run_the_installed_wheel() -> None:
    for unit in ("cellsvc-api.service", "cellsvc-worker.service"):
        cp = configparser.ConfigParser(strict=False, interpolation=None)
        cp.optionxform = str  # type: ignore[assignment,method-assign]
        cp.read(DEPLOY / unit)
        svc = cp["Service"]
        assert svc["User"] == "cellsvc"
        for key in ("ExecStart", "ExecStartPre"):
            if key in svc:
                argv = shlex.split(svc[key])
                assert argv[0] == "/opt/cellsvc/venv/bin/cellsvc", argv
                _parses(["cellsvc", *argv[1:]])
    readme = (DEPLOY / "README.md").read_text()
    assert "pip install -e" not in readme
    for must in ("CREATE ROLE", "sslmode=verify-full", "useradd", ".whl"):
        assert must in readme, must


def test_compiled_kernels_are_cached_where_the_service_can_write() -> None:
    # numba skips a cache directory it cannot write: every deployment form names a writable
    # NUMBA_CACHE_DIR and fills it with `cellsvc warm-up` (or a copy of the image's)
    docker = (DEPLOY / "Dockerfile").read_text()
    assert "NUMBA_CACHE_DIR=/opt/cellsvc/numba-cache" in docker
    assert docker.index("USER 10001") < docker.index("RUN cellsvc warm-up")
    worker = (DEPLOY / "cellsvc-worker.service").read_text()
    assert "ExecStartPre=/opt/cellsvc/venv/bin/cellsvc warm-up" in worker
    assert "NUMBA_CACHE_DIR=/var/lib/cellsvc/numba-cache" in (
        DEPLOY / "cellsvc.env.example").read_text()
    assert "StateDirectory=cellsvc" in worker
    docs = list(yaml.safe_load_all((DEPLOY / "k8s" / "worker.yaml").read_text()))
    pod = next(d for d in docs if d and d.get("kind") == "Deployment")["spec"]["template"][
        "spec"]
    init = next(c for c in pod["initContainers"] if c["name"] == "kernels")
    assert init["command"][-2:] == ["/opt/cellsvc/numba-cache/.", "/tmp/numba-cache/"]
    cfg = next(d for d in yaml.safe_load_all((DEPLOY / "k8s" / "config.yaml").read_text())
               if d and d.get("kind") == "ConfigMap")
    assert cfg["data"]["NUMBA_CACHE_DIR"] == "/tmp/numba-cache"


def test_warm_up_command_loads_every_kernel_group(capsys) -> None:
    from cellsvc.cli import main

    assert main(["warm-up"]) == 0
    out = capsys.readouterr().out
    assert all(f"{k} " in out for k in ("optimal", "graph", "collision")), out
