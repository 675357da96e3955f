"""`make up` / `make down` as local processes: up prints the URL and a key that works; down stops exactly
the processes up started."""

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from dexfactory.jobs.stack import ProcessGroup
from redis import Redis

from tests.conftest import free_port
from tests.services.conftest import REDIS_URL

pytestmark = pytest.mark.slow


def stack(*args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "dexfactory.jobs.stack", *args], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_up_then_down(tmp_path: Path, redis_db: Redis) -> None:
    state = tmp_path / "state"
    api_port, s3_port = free_port(), free_port()
    bystander = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        printed = stack("up", "--workers", "1", "--api-port", str(api_port), "--s3-port", str(s3_port),
                        "--redis-url", REDIS_URL, "--state-dir", str(state))  # fmt: skip
        key = (state / "dev-api-key").read_text().strip()
        assert f"http://127.0.0.1:{api_port}" in printed and key in printed
        group = ProcessGroup(state)
        assert group.running() == ["admitter", "api", "rl-worker", "s3", "sim-worker-0"]  # Redis was up: not started
        pids = [json.loads(p.read_text())["pid"] for p in (state / "pids").glob("*.json")]
        jobs = httpx.get(f"http://127.0.0.1:{api_port}/jobs", headers={"Authorization": f"Bearer {key}"})
        assert jobs.status_code == 200 and jobs.json()["items"] == []
        assert httpx.get(f"http://127.0.0.1:{api_port}/readyz").json()["status"] == "ready"
        again = subprocess.run([sys.executable, "-m", "dexfactory.jobs.stack", "up", "--state-dir", str(state)],
                               capture_output=True, text=True, timeout=60)  # fmt: skip
        assert again.returncode != 0 and "already up" in again.stderr
    finally:
        printed = stack("down", "--state-dir", str(state))
    assert "stopped" in printed and ProcessGroup(state).running() == []
    assert all(not Path(f"/proc/{pid}").exists() or _zombie(pid) for pid in pids)
    assert bystander.poll() is None  # not ours to stop
    bystander.kill()
    bystander.wait()
    assert stack("down", "--state-dir", str(state)).strip() == "nothing was running"


def _zombie(pid: int) -> bool:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"


def test_redis_port_of_urls_with_and_without_one() -> None:
    from dexfactory.jobs.stack import redis_port

    assert redis_port("redis://127.0.0.1:6380/1") == 6380
    assert redis_port("redis://localhost/1") == 6379
    assert redis_port("redis://:secret@redis:6390") == 6390
