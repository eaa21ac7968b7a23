"""The same quick grid, unchanged, against a Ray cluster started with ``ray start --head`` (2 CPUs), joined
with ``--address 127.0.0.1:<port>``.

The cluster is started in its own session with ``--block`` and stopped by signalling that session's process
group, so the test ends exactly the processes it started (``ray stop`` would stop every Ray runtime of the
user on the machine). Ray may bind its services to the machine's own address besides loopback; the test
connects through loopback only.
"""

import os
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from cavshield.cli import main
from tests.reproduce.test_quick import check_report


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(address: str, process, timeout: float = 90.0) -> None:
    import ray

    deadline = time.monotonic() + timeout
    while True:
        if process.poll() is not None:
            raise RuntimeError(f"ray start exited with {process.returncode}: {process.stdout.read()}")
        try:
            ray.init(address=address, include_dashboard=False, logging_level="ERROR")
            ray.shutdown()
            return
        except Exception:  # not up yet
            if time.monotonic() > deadline:
                raise
            time.sleep(1.0)


@pytest.mark.slow
def test_quick_grid_on_a_ray_cluster(tmp_path, capsys):
    """``cavshield reproduce --quick --address`` runs every cell on the started cluster and writes the same
    report structure as the local run, with every invariant holding."""
    import ray

    import cavshield

    if ray.is_initialized():
        ray.shutdown()
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths have a length limit
    root = str(Path(cavshield.__file__).resolve().parent.parent)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
    command = ["ray", "start", "--head", "--block", "--port", str(port), "--num-cpus", "2"]
    command += ["--node-ip-address", "127.0.0.1", "--include-dashboard=false", "--disable-usage-stats"]
    command += ["--ray-client-server-port", str(_free_port()), "--dashboard-agent-listen-port", str(_free_port())]
    command += ["--temp-dir", temp]
    head = subprocess.Popen(
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    address = f"127.0.0.1:{port}"
    try:
        _wait_for(address, head)
        out = tmp_path / "cluster"
        assert main(["reproduce", "--quick", "--out", str(out), "--address", address, "--no-progress"]) == 0
        text = check_report(out)
        assert f"cluster at {address}" in text
        assert "52 computed, 0 failed" in capsys.readouterr().out
    finally:
        if ray.is_initialized():
            ray.shutdown()
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(timeout=30)
