"""Issue 29, findings 7 and 12: the deployment files, checked offline.

- Pod Security Standards "restricted" (the checks of the Kubernetes documentation's
  restricted profile, as a small policy function; shown to fail on a pod that breaks it),
  on every pod template: non-root, seccomp RuntimeDefault, no privilege escalation,
  capabilities dropped (ALL), no host namespaces/paths/ports, no privileged containers;
  plus: no service-account token mounted, images pinned by digest, resource limits.
- Probes: HTTP liveness on /livez (fails on a stuck event loop: tested on a real server),
  startup probes, worker liveness by its alive file (tested with the real worker loop).
- PodDisruptionBudgets and NetworkPolicies exist and select the pods; replicas agree with
  the autoscalers' minimum; one source of queue depth for the scalers.
- Migrations before the new pods: every Deployment waits in an init container for the
  schema (`cellsvc db wait`, the API's own check), the migrate Job is a pre-upgrade hook.
- Secrets: no password in any database URL (k8s ConfigMap, compose); compose services are
  read-only with limits and no capabilities; .dockerignore keeps .git/.venv/databases out.
"""

from __future__ import annotations

import copy
import fnmatch
from pathlib import Path
from typing import Any

import kubernetes_validate
import yaml
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"


def _docs() -> list[dict[str, Any]]:
    out = []
    for f in sorted((DEPLOY / "k8s").glob("*.yaml")):
        out += [d for d in yaml.safe_load_all(f.read_text()) if d]
    return out


def _pods(docs: list[dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    return [(d["metadata"]["name"], d["spec"]["template"]["spec"]) for d in docs
            if d["kind"] in ("Deployment", "Job", "StatefulSet", "DaemonSet")]


def restricted_violations(pod: dict[str, Any]) -> list[str]:
    """Pod Security Standards, restricted profile (v1.30), for one pod spec."""
    bad = []
    psc = pod.get("securityContext", {})
    for k in ("hostNetwork", "hostPID", "hostIPC"):
        if pod.get(k):
            bad.append(k)
    for v in pod.get("volumes", []):
        allowed = {"name", "emptyDir", "configMap", "secret", "projected", "downwardAPI",
                   "persistentVolumeClaim", "ephemeral", "csi"}
        if set(v) - allowed:
            bad.append(f"volume {v['name']}: {sorted(set(v) - allowed)}")
    for c in pod.get("containers", []) + pod.get("initContainers", []):
        sc = c.get("securityContext", {})
        where = c["name"]
        if sc.get("privileged"):
            bad.append(f"{where}: privileged")
        if sc.get("allowPrivilegeEscalation") is not False:
            bad.append(f"{where}: allowPrivilegeEscalation not false")
        if sc.get("runAsNonRoot", psc.get("runAsNonRoot")) is not True:
            bad.append(f"{where}: runAsNonRoot")
        if sc.get("runAsUser", psc.get("runAsUser")) == 0:
            bad.append(f"{where}: runAsUser 0")
        seccomp = sc.get("seccompProfile", psc.get("seccompProfile", {})).get("type")
        if seccomp not in ("RuntimeDefault", "Localhost"):
            bad.append(f"{where}: seccompProfile {seccomp}")
        caps = sc.get("capabilities", {})
        if "ALL" not in caps.get("drop", []):
            bad.append(f"{where}: capabilities.drop lacks ALL")
        if set(caps.get("add", [])) - {"NET_BIND_SERVICE"}:
            bad.append(f"{where}: capabilities.add {caps['add']}")
        for p in c.get("ports", []):
            if p.get("hostPort"):
                bad.append(f"{where}: hostPort")
    return bad


def test_every_pod_meets_the_restricted_pod_security_level() -> None:
    docs = _docs()
    pods = _pods(docs)
    assert {n for n, _ in pods} >= {"cellsvc-api", "cellsvc-worker", "cellsvc-migrate-0-1-0"}
    for name, pod in pods:
        assert restricted_violations(pod) == [], name
        assert pod.get("automountServiceAccountToken") is False, name
        for c in pod.get("containers", []) + pod.get("initContainers", []):
            assert "@sha256:" in c["image"], (name, c["name"], c["image"])  # immutable
            assert c["resources"]["limits"]["memory"], (name, c["name"])
            assert c["securityContext"]["readOnlyRootFilesystem"] is True, (name, c["name"])
    ns = next(d for d in docs if d["kind"] == "Namespace")
    assert ns["metadata"]["labels"]["pod-security.kubernetes.io/enforce"] == "restricted"
    # the policy check can fail: the manifests before issue 29 broke it
    _, api = next(p for p in pods if p[0] == "cellsvc-api")
    for breakage in (lambda p: p["securityContext"].pop("seccompProfile"),
                     lambda p: p["containers"][0]["securityContext"].pop("capabilities"),
                     lambda p: p["containers"][0]["securityContext"].update(
                         allowPrivilegeEscalation=True),
                     lambda p: p.update(hostNetwork=True),
                     lambda p: p["volumes"].append({"name": "h", "hostPath": {"path": "/"}})):
        bad = copy.deepcopy(api)
        breakage(bad)
        assert restricted_violations(bad), breakage


def test_new_objects_validate_against_the_kubernetes_schema() -> None:
    for d in _docs():
        if not d["apiVersion"].startswith("keda.sh/"):
            kubernetes_validate.validate(d, "1.30.0", strict=True)


def test_probes_pdbs_network_policies_and_replicas() -> None:
    docs = _docs()
    by = {(d["kind"], d["metadata"]["name"]): d for d in docs}
    api = by[("Deployment", "cellsvc-api")]["spec"]
    c = api["template"]["spec"]["containers"][0]
    assert c["livenessProbe"]["httpGet"]["path"] == "/livez"
    assert c["startupProbe"]["httpGet"]["path"] == "/livez"
    assert c["readinessProbe"]["httpGet"]["path"] == "/healthz"
    worker = by[("Deployment", "cellsvc-worker")]["spec"]
    w = worker["template"]["spec"]["containers"][0]
    alive = {e["name"]: e["value"] for e in w["env"]}["CELLSVC_WORKER_ALIVE_FILE"]
    for probe in ("livenessProbe", "startupProbe"):
        argv = w[probe]["exec"]["command"]
        assert argv[:2] == ["cellsvc", "alive"] and alive in argv
    for comp, dep in (("api", api), ("worker", worker)):
        pdb = by[("PodDisruptionBudget", f"cellsvc-{comp}")]["spec"]
        assert pdb["selector"]["matchLabels"].items() <= dep["template"]["metadata"][
            "labels"].items()
        assert pdb["minAvailable"] < dep["replicas"]  # a node drain can proceed
        init = dep["template"]["spec"]["initContainers"][0]
        assert init["command"][:3] == ["cellsvc", "db", "wait"]  # migrations first
    hpa = by[("HorizontalPodAutoscaler", "cellsvc-worker")]["spec"]
    so = by[("ScaledObject", "cellsvc-worker")]["spec"]
    assert hpa["minReplicas"] == so["minReplicaCount"] == worker["replicas"]
    assert hpa["metrics"][0]["external"]["metric"]["name"] == "cellsvc_queue_depth"
    assert "max(cellsvc_queue_depth)" in (DEPLOY / "k8s" / "hpa.yaml").read_text()
    assert so["triggers"][0]["type"] == "postgresql"
    pols = [d for d in docs if d["kind"] == "NetworkPolicy"]
    deny = next(p for p in pols if p["spec"]["podSelector"] == {})
    assert set(deny["spec"]["policyTypes"]) == {"Ingress", "Egress"}
    assert any(p["spec"]["podSelector"].get("matchLabels", {}).get(
        "app.kubernetes.io/component") == "api" for p in pols)
    mig = by[("Job", "cellsvc-migrate-0-1-0")]["metadata"]["annotations"]
    assert "pre-upgrade" in mig["helm.sh/hook"]


def _no_password(url: str) -> None:
    assert make_url(url).password is None, url


def test_no_database_password_in_any_url() -> None:
    cfg = next(d for d in _docs() if d["kind"] == "ConfigMap")
    _no_password(cfg["data"]["CELLSVC_DATABASE_URL"])
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    for name in ("migrate", "api", "worker"):
        svc = compose["services"][name]
        _no_password(svc["environment"]["CELLSVC_DATABASE_URL"])
        assert "PGPASSWORD" in svc["environment"]
        assert svc["read_only"] is True and svc["cap_drop"] == ["ALL"]
        assert svc["mem_limit"] and svc["cpus"] and svc["pids_limit"]
        assert "no-new-privileges:true" in svc["security_opt"]


def test_dockerignore_keeps_vcs_venv_and_databases_out() -> None:
    pats = [ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]

    def ignored(path: str) -> bool:  # Docker's rules, for the patterns used there
        parts = path.split("/")
        prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
        for pat in pats:
            anywhere = pat.startswith("**/")
            pat = pat.removeprefix("**/")
            for pre in prefixes:
                cands = [pre] + ([pre.split("/", j)[-1] for j in range(1, pre.count("/") + 1)]
                                 if anywhere else [])
                if any(fnmatch.fnmatchcase(c, pat) for c in cands):
                    return True
        return False

    for p in (".git/config", ".venv/bin/python", "cellsvc.db", "demo-out/x.html",
              "cellsvc/__pycache__/a.pyc", ".env"):
        assert ignored(p), p
    for p in ("cellsvc/api/app.py", "pyproject.toml", "migrations/env.py", "setup.py",
              "deploy/Dockerfile"):
        assert not ignored(p), p


def test_db_wait_returns_at_head_and_times_out_before(tmp_path: Path) -> None:
    from cellsvc.cli import main
    from cellsvc.store.migrate import upgrade

    url = f"sqlite:///{tmp_path / 'w.db'}"
    assert main(["db", "wait", "--db", url, "--timeout", "0.3", "--interval", "0.1"]) == 1
    upgrade(url)
    assert main(["db", "wait", "--db", url, "--timeout", "5", "--interval", "0.1"]) == 0
