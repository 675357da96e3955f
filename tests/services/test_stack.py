"""`make up` / `make down` as local processes: up prints the URL and a key that works; down stops exactly
the processes up started, and whatever those started."""

import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from redis import Redis

from services.local_stack import ProcessGroup, down, redis_port
from tests.conftest import free_port
from tests.services.conftest import REDIS_URL

#: A child that ignores SIGTERM (as PPO's environment subprocesses do); it writes its pid to the file its
#: argument names once it does.
STUBBORN_CHILD = """
import os, pathlib, signal, sys, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
pathlib.Path(sys.argv[1] + ".tmp").write_text(str(os.getpid()))
os.replace(sys.argv[1] + ".tmp", sys.argv[1])
time.sleep(600)
"""
#: A service that starts that child (code, pid file) and sleeps; it stops at SIGTERM, as Python does.
SPAWNING_SERVICE = (
    "import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', *sys.argv[1:]]); time.sleep(600)"
)


def stack(*args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "services.local_stack", *args], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_down_stops_what_a_service_started(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    state, pid_file = tmp_path / "state", tmp_path / "child.pid"
    argv = [sys.executable, "-c", SPAWNING_SERVICE, STUBBORN_CHILD, str(pid_file)]
    service = ProcessGroup(state).start("spawner", argv, {})
    deadline = time.monotonic() + 30
    while not pid_file.exists():
        assert time.monotonic() < deadline and service.poll() is None, "the service's child did not start"
        time.sleep(0.05)
    child = int(pid_file.read_text())
    try:
        down(state, timeout_s=1.0)
    finally:
        service.wait(timeout=10)
    printed = capsys.readouterr().out
    assert f"stopped spawner (pid {service.pid}, its processes {child})" in printed
    assert f"spawner: SIGKILL after 1 s for pid(s) {child}\n" in printed  # the service itself took SIGTERM
    assert _gone(child) and ProcessGroup(state).running() == []


def test_down_leaves_a_pid_that_now_names_another_process_alone(tmp_path: Path) -> None:
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True)
    try:
        pids = tmp_path / "state" / "pids"
        pids.mkdir(parents=True)
        (pids / "api.json").write_text(json.dumps({"pid": other.pid, "started": "1", "argv": ["uvicorn"]}))
        assert ProcessGroup(tmp_path / "state").stop(timeout_s=1.0) == []
        assert other.poll() is None and not list(pids.glob("*.json"))
    finally:
        other.kill()
        other.wait()


@pytest.mark.slow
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
        assert group.running() == ["api", "bc-worker", "rl-worker", "s3", "sim-worker-0"]  # Redis was up: not started
        pids = [json.loads(p.read_text())["pid"] for p in (state / "pids").glob("*.json")]
        jobs = httpx.get(f"http://127.0.0.1:{api_port}/jobs", headers={"Authorization": f"Bearer {key}"})
        assert jobs.status_code == 200 and jobs.json()["items"] == []
        assert httpx.get(f"http://127.0.0.1:{api_port}/readyz").json()["status"] == "ready"
        again = subprocess.run([sys.executable, "-m", "services.local_stack", "up", "--state-dir", str(state)],
                               capture_output=True, text=True, timeout=60)  # fmt: skip
        assert again.returncode != 0 and "already up" in again.stderr
    finally:
        printed = stack("down", "--state-dir", str(state))
    assert "stopped" in printed and ProcessGroup(state).running() == []
    assert all(_gone(pid) for pid in pids)
    assert bystander.poll() is None  # not ours to stop
    bystander.kill()
    bystander.wait()
    assert stack("down", "--state-dir", str(state)).strip() == "nothing was running"


def _gone(pid: int) -> bool:
    """No such process, or only its exit status is left (a zombie its parent has not reaped yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_redis_port_of_urls_with_and_without_one() -> None:
    assert redis_port("redis://127.0.0.1:6380/1") == 6380
    assert redis_port("redis://localhost/1") == 6379
    assert redis_port("redis://:secret@redis:6390") == 6390
