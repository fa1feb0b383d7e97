"""A two-node Ray cluster on loopback (a ``ray start --head`` and a ``ray start --address`` on
this machine, one CPU each, in their own temp dir and process groups): ``inspect-env eval`` and
a small ``inspect-env sweep`` run on it with ``--ray HOST:PORT``, the second node is killed
mid-run, and the results equal the serial run's. Slow (Ray start-up); skipped without Ray.
Only the processes this test started are stopped (never ``ray stop``, which would stop every
Ray on the machine)."""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
RAY = Path(sys.executable).parent / "ray"
CLI = Path(sys.executable).parent / "inspect-env"
EVAL = ["--scenario", "randomised", "--episodes", "6", "--duration", "4", "--seed", "2"]
EVAL += ["--no-plots"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _node(*args: str, temp: str) -> subprocess.Popen:
    cmd = [str(RAY), "start", "--block", "--num-cpus=1", "--node-ip-address=127.0.0.1"]
    cmd += [*args, f"--temp-dir={temp}", "--disable-usage-stats"]
    log = open(Path(temp) / f"node-{len(os.listdir(temp))}.log", "w")  # noqa: SIM115
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=30)


def _wait_for_cpus(address: str, n: int, timeout_s: float = 120) -> None:
    code = (
        "import ray, time, sys\n"
        f"ray.init(address={address!r}, logging_level='error')\n"
        f"t = time.time()\n"
        f"while ray.cluster_resources().get('CPU', 0) < {n} and time.time() - t < {timeout_s}:\n"
        "    time.sleep(0.5)\n"
        f"sys.exit(0 if ray.cluster_resources().get('CPU', 0) >= {n} else 1)\n"
    )
    assert subprocess.run([sys.executable, "-c", code], timeout=timeout_s + 60).returncode == 0


@pytest.fixture
def cluster(monkeypatch):
    """``(address, start_second_node)``: the head runs; each call adds a one-CPU node. The
    cluster's token (Ray >= 2.61 refuses to start a cluster without one) is made for this test
    in its temp dir and given to every process through ``RAY_AUTH_TOKEN_PATH``, as
    docs/cluster.md says; the user's ``~/.ray/auth_token`` is neither read nor written."""
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'inspect-env[ray]'")
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit
    token = Path(temp) / "auth_token"
    token.write_text(secrets.token_hex(32))  # what `ray get-auth-token --generate` writes
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))  # the nodes and the CLI inherit it
    monkeypatch.delenv("RAY_AUTH_TOKEN", raising=False)
    port = _free_port()
    address = f"127.0.0.1:{port}"
    nodes = [_node("--head", f"--port={port}", "--include-dashboard=false", temp=temp)]

    def second() -> subprocess.Popen:
        nodes.append(_node(f"--address={address}", temp=temp))
        _wait_for_cpus(address, 2)
        return nodes[-1]

    try:
        _wait_for_cpus(address, 1)
        yield address, second
    finally:
        for proc in reversed(nodes):
            _stop(proc)


def _run_and_kill(argv: list[str], count, node: subprocess.Popen) -> int:
    """Run the CLI; kill ``node`` once ``count()`` (finished episodes) reaches 2."""
    proc = subprocess.Popen([str(CLI), *argv], env={**os.environ, "MUJOCO_GL": "egl"})
    while proc.poll() is None and node.poll() is None:
        if count() >= 2:
            _stop(node)
        time.sleep(0.2)
    return proc.wait(timeout=600)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.is_file() else []


def _cli(*argv: str) -> int:
    return subprocess.run([str(CLI), *argv], env={**os.environ, "MUJOCO_GL": "egl"}).returncode


def test_eval_and_sweep_on_two_nodes_lose_nothing_when_one_dies(cluster, tmp_path):
    address, second = cluster
    # a client without the cluster's token is refused in one line that says where it goes
    env = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_TOKEN_PATH"}
    env.update(HOME=str(tmp_path), MUJOCO_GL="egl")  # no ~/.ray/auth_token there
    argv = [str(CLI), "eval", *EVAL, "--ray", address, "--out", str(tmp_path / "no")]
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "authentication token" in done.stderr, done.stderr
    assert "docs/cluster.md" in done.stderr and not (tmp_path / "no").exists()
    serial, out = tmp_path / "serial", tmp_path / "ray"
    assert _cli("eval", *EVAL, "--workers", "1", "--out", str(serial)) == 0
    node = second()
    csvs = out / "randomised" / "episodes"
    argv = ["eval", *EVAL, "--ray", address, "--out", str(out)]
    assert _run_and_kill(argv, lambda: len(list(csvs.glob("*.csv"))), node) == 0
    assert node.poll() is not None  # the node did die mid-run
    want = json.loads((serial / "randomised" / "results.json").read_text())["episodes"]
    got = json.loads((out / "randomised" / "results.json").read_text())
    assert got["complete"] is True and got["episodes"] == want

    sweep = ["sweep", "--param", "s=0.6,0.9", "--episodes", "3", "--duration", "3", "--no-plots"]
    assert _cli(*sweep, "--workers", "1", "--out", str(tmp_path / "s1")) == 0
    node = second()
    jsonl = tmp_path / "s2" / "episodes.jsonl"
    argv = [*sweep, "--ray", address, "--out", str(tmp_path / "s2")]
    assert _run_and_kill(argv, lambda: len(_lines(jsonl)), node) == 0
    assert node.poll() is not None
    rows = [sorted(_lines(tmp_path / d / "episodes.jsonl")) for d in ("s1", "s2")]
    assert len(rows[0]) == 9 and rows[0] == rows[1]
