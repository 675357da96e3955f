"""The whole factory as local processes (``make up WORKERS=n`` / ``make down``): the compose topology for
people without docker, and for tests and benchmarks.

Redis (the one on 127.0.0.1:6379 when it answers, else a ``redis-server`` started here), the S3 endpoint
(``moto_server`` on loopback, in memory: its objects go with ``make down``), the API on 127.0.0.1:8000 and its
admitter, n sim workers and an rl worker. Every process started is recorded in ``.dexfactory/pids/<name>.json`` (pid and
command line); ``down`` stops exactly those, and only while the pid still runs that command line.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlparse

from dexfactory.settings import Settings

REPO_ROOT = Path(__file__).resolve().parents[3]
STATE_DIR = REPO_ROOT / ".dexfactory"
DEV_TENANT = "dev"


def settings_env(settings: Settings) -> dict[str, str]:
    """``DEXFACTORY_*`` variables that make a child process read these settings."""
    env: dict[str, str] = {}
    for name, value in settings.model_dump().items():
        if value is None:
            continue
        if name == "s3_secret_key":
            value = settings.s3_secret_key.get_secret_value()
        env[f"DEXFACTORY_{name.upper()}"] = json.dumps(value) if isinstance(value, dict) else str(value)
    return env


def sim_env() -> dict[str, str]:
    """What simulating children need: headless rendering and the offline robot models."""
    env = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    menagerie = os.environ.get("MENAGERIE_ROOT") or str(REPO_ROOT.parent / "shared" / "menagerie")
    if Path(menagerie).is_dir():
        env["MENAGERIE_ROOT"] = menagerie
    return env


def wait_until_listening(port: int, timeout_s: float = 30.0, host: str = "127.0.0.1") -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listening on {host}:{port} after {timeout_s:g} s")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def moto_command(port: int) -> list[str]:
    """An in-memory S3 endpoint (moto_server) on loopback: this environment's, not a shim on PATH."""
    moto = str(Path(sys.executable).with_name("moto_server"))
    if not Path(moto).is_file():
        moto = shutil.which("moto_server") or "moto_server"
    return [moto, "-H", "127.0.0.1", "-p", str(port)]


def api_command(port: int, workers: int = 1) -> list[str]:
    """uvicorn serving the API factory; ``workers`` > 1 runs that many API processes on the one port."""
    return [sys.executable, "-m", "uvicorn", "--factory", "services.api.main:create_app",
            "--host", "127.0.0.1", "--port", str(port), "--no-access-log", "--workers", str(workers)]  # fmt: skip


def admitter_command() -> list[str]:
    return [sys.executable, "-m", "services.api.admitter"]


#: The API's environment beside an admitter process: it leaves admission to that process.
API_BESIDE_ADMITTER = {"DEXFACTORY_ADMIT_IN_API": "false"}


def worker_command(queue: str = "sim") -> list[str]:
    return [sys.executable, "-m", "services.sim_worker", "--queue", queue]


class ProcessGroup:
    """Processes started in the background, each recorded by a pid file under ``state_dir``."""

    def __init__(self, state_dir: Path = STATE_DIR) -> None:
        self.pids = state_dir / "pids"
        self.logs = state_dir / "logs"

    def start(self, name: str, argv: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        self.pids.mkdir(parents=True, exist_ok=True)
        self.logs.mkdir(parents=True, exist_ok=True)
        with (self.logs / f"{name}.log").open("ab") as log:
            proc = subprocess.Popen(
                argv, env={**os.environ, **env}, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, start_new_session=True,  # outlives `make up`; its own signal group
            )  # fmt: skip
        # The start time identifies the process (a pid may be reused by another once this one is gone).
        entry = {"pid": proc.pid, "started": _start_time(proc.pid), "argv": argv}
        (self.pids / f"{name}.json").write_text(json.dumps(entry))
        return proc

    def running(self) -> list[str]:
        return sorted(p.stem for p in self.pids.glob("*.json") if _alive(json.loads(p.read_text())))

    def stop(self, timeout_s: float = 15.0) -> list[str]:
        """SIGTERM every recorded process (workers finish their rollout), SIGKILL what is left after
        ``timeout_s``. Returns the names stopped."""
        entries = {p: json.loads(p.read_text()) for p in sorted(self.pids.glob("*.json"))}
        live = {p: e for p, e in entries.items() if _alive(e)}
        for entry in live.values():
            os.kill(entry["pid"], signal.SIGTERM)
            os.kill(entry["pid"], signal.SIGCONT)  # a paused (SIGSTOP) process takes SIGTERM only once resumed
        deadline = time.monotonic() + timeout_s
        while any(_alive(e) for e in live.values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        for entry in live.values():
            if _alive(entry):
                os.kill(entry["pid"], signal.SIGKILL)
        for path in entries:
            path.unlink()
        return [p.stem for p in live]


def _stat(pid: int) -> list[str] | None:
    """/proc/<pid>/stat fields after the command name (state is [0], start time [19])."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _start_time(pid: int) -> str | None:
    fields = _stat(pid)
    return fields[19] if fields else None


def _alive(entry: dict[str, object]) -> bool:
    """The recorded process still runs: same pid and same start time, and not a zombie."""
    fields = _stat(int(str(entry["pid"])))
    return fields is not None and fields[0] != "Z" and fields[19] == entry["started"]


def _redis_up(url: str) -> bool:
    from redis import Redis
    from redis.exceptions import RedisError

    try:
        return bool(Redis.from_url(url, socket_connect_timeout=1).ping())
    except RedisError:
        return False


def redis_port(url: str) -> int:
    """The port a redis:// URL names (6379 when it names none, as in ``redis://host/1``)."""
    return urlparse(url).port or 6379


def dev_api_key(state_dir: Path = STATE_DIR) -> str:
    """The development key, kept across ``make up`` runs so scripts keep working."""
    path = state_dir / "dev-api-key"
    if path.is_file():
        return path.read_text().strip()
    state_dir.mkdir(parents=True, exist_ok=True)
    key = f"dxf-dev-{secrets.token_urlsafe(24)}"
    path.write_text(key + "\n")
    path.chmod(0o600)
    return key


def up(workers: int, api_port: int, s3_port: int, redis_url: str, state_dir: Path = STATE_DIR) -> None:
    group = ProcessGroup(state_dir)
    if group.running():
        raise SystemExit(f"already up ({', '.join(group.running())}); run `make down` first")
    group.stop()  # clears stale pid files
    if not _redis_up(redis_url):
        server = shutil.which("redis-server")
        if server is None:
            raise SystemExit(f"no Redis at {redis_url} and no redis-server on PATH")
        port = redis_port(redis_url)
        group.start("redis", [server, "--port", str(port), "--bind", "127.0.0.1", "--save", ""], {})
        wait_until_listening(port)
    group.start("s3", moto_command(s3_port), {})
    wait_until_listening(s3_port)
    key = dev_api_key(state_dir)
    settings = Settings(
        store_uri="s3://dexfactory/factory",
        s3_endpoint=f"127.0.0.1:{s3_port}",
        redis_url=redis_url,
        api_keys={key: DEV_TENANT},
    )
    env = {**settings_env(settings), **sim_env()}
    group.start("admitter", admitter_command(), env)
    group.start("api", api_command(api_port), {**env, **API_BESIDE_ADMITTER})
    for i in range(workers):
        group.start(f"sim-worker-{i}", worker_command("sim"), env)
    group.start("rl-worker", worker_command("rl"), env)
    wait_until_listening(api_port)
    print(f"dexfactory is up: API http://127.0.0.1:{api_port} (docs at /docs), {workers} sim worker(s), 1 rl worker")
    print(f"development API key (tenant {DEV_TENANT!r}, also in {state_dir / 'dev-api-key'}):")
    print(f"  {key}")
    print(f"  curl -H 'Authorization: Bearer {key}' http://127.0.0.1:{api_port}/jobs")
    print(f"logs in {group.logs}; stop with `make down`")


def down(state_dir: Path = STATE_DIR) -> None:
    stopped = ProcessGroup(state_dir).stop()
    print(f"stopped {', '.join(stopped)}" if stopped else "nothing was running")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="the dexfactory stack as local processes")
    sub = parser.add_subparsers(dest="command", required=True)
    start = sub.add_parser("up", help="start Redis (unless running), S3 (moto), the API and the workers")
    start.add_argument("--workers", type=int, default=2, help="sim workers")
    start.add_argument("--api-port", type=int, default=8000)
    start.add_argument("--s3-port", type=int, default=9000)
    start.add_argument("--redis-url", default="redis://127.0.0.1:6379/1")
    stop = sub.add_parser("down", help="stop what `up` started")
    for command in (start, stop):
        command.add_argument("--state-dir", type=Path, default=STATE_DIR, help="pid files, logs, the dev key")
    args = parser.parse_args(argv)
    if args.command == "up":
        up(args.workers, args.api_port, args.s3_port, args.redis_url, args.state_dir)
    else:
        down(args.state_dir)


if __name__ == "__main__":
    main()
