"""A real Ray cluster on loopback (token auth on), the smoke job submitted with `ray job submit
--working-dir` (through launch/submit.sh), waited for to SUCCEEDED, its run folder checked, the cluster stopped.

The head runs `ray start --head --block` in its own session and is stopped by signalling that
session's processes: `ray stop --force` would kill every Ray process on the host, other users'
included (it matches by process name).
"""
from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from test_cli import REPO, check_run_dir

def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _ray_cli() -> str:
    return str(Path(sys.executable).with_name("ray"))


def _session_pids(sid: int) -> list[int]:
    pids = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                if os.getsid(int(name)) == sid:
                    pids.append(int(name))
            except (ProcessLookupError, PermissionError):
                pass
    return pids


def _stop_session(head: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL, every process of the head's session (started by us, by id)."""
    for sig, grace in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        for pid in _session_pids(head.pid):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.time() + grace
        while time.time() < deadline:
            head.poll()  # reap the head so it leaves the process table
            if not _session_pids(head.pid):
                return
            time.sleep(0.5)


@pytest.fixture(scope="module")
def ray_cluster():
    """A head node on 127.0.0.1 with token auth; yields (env with the token, gcs address, dashboard url)."""
    temp = Path(tempfile.mkdtemp(prefix="frjob"))  # short: Ray's socket paths must stay < 108 bytes
    gcs, dash, client, agent = _free_ports(4)
    env = dict(os.environ, RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(16),
               RAY_USAGE_STATS_ENABLED="0", PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    log = open(temp / "head.log", "w")
    head = subprocess.Popen(
        [_ray_cli(), "start", "--head", "--block", f"--port={gcs}", "--node-ip-address=127.0.0.1",
         "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", f"--ray-client-server-port={client}",
         f"--dashboard-agent-listen-port={agent}", "--include-dashboard=true", "--num-cpus=2",
         "--object-store-memory=200000000", "--disable-usage-stats", f"--temp-dir={temp / 'ray'}"],
        env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{dash}"
    try:
        deadline = time.time() + 90
        while True:
            assert head.poll() is None, (temp / "head.log").read_text()[-3000:]
            probe = subprocess.run([_ray_cli(), "job", "list", "--address", url], env=env, capture_output=True,
                                   text=True, timeout=60)
            if probe.returncode == 0:
                break
            assert time.time() < deadline, f"dashboard not up: {probe.stderr[-2000:]}"
            time.sleep(2)
        yield env, f"127.0.0.1:{gcs}", url
    finally:
        _stop_session(head)
        log.close()
        shutil.rmtree(temp, ignore_errors=True)


def _job(env: dict, url: str, *args: str, timeout: int = 60) -> subprocess.CompletedProcess:
    return subprocess.run([_ray_cli(), "job", *args, "--address", url], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.ray
@pytest.mark.slow
def test_submit_smoke_job_to_a_token_auth_cluster(ray_cluster, tmp_path):
    env, gcs, url = ray_cluster
    # Auth is on: without the token the Jobs API refuses.
    no_token = {k: v for k, v in env.items() if k not in ("RAY_AUTH_TOKEN", "RAY_AUTH_MODE")}
    refused = subprocess.run([_ray_cli(), "job", "list", "--address", url], env=no_token, capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode != 0 and "uthentication" in refused.stdout + refused.stderr

    run_dir = tmp_path / "job_run"
    sub_id = f"fleet-smoke-{secrets.token_hex(3)}"
    sub = subprocess.run(
        ["bash", str(REPO / "launch" / "submit.sh"), f"ray.address={gcs}", f"hydra.run.dir={run_dir}",
         f"bc_cache_dir={tmp_path / 'bc'}"],
        env=dict(env, RAY_DASHBOARD=url, PRESET="smoke", FLEET_RAY_OUTPUTS=str(tmp_path / "outputs"),
                 SUBMIT_ARGS=f"--no-wait --submission-id {sub_id}"),
        capture_output=True, text=True, timeout=120)
    assert sub.returncode == 0, sub.stdout[-2000:] + sub.stderr[-2000:]

    status, deadline = "", time.time() + 240
    final = re.compile(rf"Job '{sub_id}' (succeeded|failed|was stopped)", re.IGNORECASE)
    while time.time() < deadline:
        st = _job(env, url, "status", sub_id)
        found = final.search(st.stdout + st.stderr)
        if found:
            status = found.group(1).upper()
            break
        time.sleep(3)
    logs = _job(env, url, "logs", sub_id).stdout
    assert status == "SUCCEEDED", f"job status {status or 'timeout'}; logs:\n{logs[-4000:]}"
    check_run_dir(run_dir, "shared", "s2_suburban", 2, 2)
    assert "fleet_ray run" in logs  # the summary table the entry point prints


def test_launch_files_are_well_formed():
    import jsonschema
    import ray
    import yaml

    schema = json.loads((Path(ray.__file__).parent / "autoscaler" / "ray-schema.json").read_text())
    cluster = yaml.safe_load((REPO / "launch" / "cluster.yaml").read_text())
    jsonschema.validate(cluster, schema)
    assert "RAY_AUTH_MODE=token" in " ".join(cluster["head_start_ray_commands"] + cluster["worker_start_ray_commands"])
    for script in ("submit.sh", "sweep_s2.sh"):
        assert subprocess.run(["bash", "-n", str(REPO / "launch" / script)]).returncode == 0
    for variant, base in (("cpu", "rayproject/ray:2.60.0-py311"), ("gpu", "rayproject/ray:2.60.0-py311-gpu")):
        text = (REPO / "docker" / f"Dockerfile.{variant}").read_text()
        # a regular install (the configs travel inside the package), not an editable one
        assert f"FROM {base}\n" in text and "RUN pip install --no-cache-dir .\n" in text and " -e " not in text
