"""``tensorboard --logdir`` works in the installed environment (issue 12, item 3).

TensorBoard < 2.21 imports ``pkg_resources`` when it starts; setuptools 82 no longer ships it, and torch pulls in a
recent setuptools, so the project pins ``setuptools<82`` (pyproject.toml). The test starts the installed
``tensorboard`` on a free loopback port, reads one scalar that SB3's logger wrote over HTTP, and stops it by its PID.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request

from stable_baselines3.common.logger import configure


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _get(url: str) -> object:
    with urllib.request.urlopen(url, timeout=5) as response:  # loopback only
        return json.loads(response.read().decode())


def test_tensorboard_serves_a_scalar_over_http(tmp_path):
    logdir = tmp_path / "tb"
    logger = configure(str(logdir / "run_1"), ["tensorboard"])
    for step, value in enumerate((0.25, 0.5, 0.75)):
        logger.record("train/value", value)
        logger.dump(step=step)
    logger.close()

    script = os.path.join(os.path.dirname(sys.executable), "tensorboard")
    command = [script] if os.path.exists(script) else [sys.executable, "-m", "tensorboard.main"]
    port = _free_port()
    proc = subprocess.Popen(
        [*command, "--logdir", str(logdir), "--host", "127.0.0.1", "--port", str(port), "--reload_interval", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}/data/plugin/scalars"
    query = urllib.parse.urlencode({"run": "run_1", "tag": "train/value"})
    values = None
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                values = _get(f"{base}/scalars?{query}")
                if values:
                    break
            except (urllib.error.URLError, ConnectionError, ValueError):
                pass
            time.sleep(0.5)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
        try:
            output = proc.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            output = proc.communicate()[0]
    assert values, f"tensorboard served no scalar (exit status {proc.returncode}):\n{output[-3000:]}"
    # each entry is [wall_time, step, value]
    assert [row[1] for row in values] == [0, 1, 2]
    assert [row[2] for row in values] == [0.25, 0.5, 0.75]
