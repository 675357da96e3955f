"""The whole factory as local processes (``make up WORKERS=n`` / ``make down``): the compose topology for
people without docker, and for tests and benchmarks. A development tool, not part of the core library.

Redis (the one on 127.0.0.1:6379 when it answers, else a ``redis-server`` started here), the S3 server
(SeaweedFS on loopback, ``services.seaweedfs``: its objects stay in ``.dexfactory/s3`` from one ``make up`` to
the next; the services' identity and the presign identity get fresh random keys at each), the API on
127.0.0.1:8000, n sim workers, an rl and a bc worker. Each service starts as the leader of its own session
and process group, recorded in ``.dexfactory/pids/<name>.json`` (pid, start time, command line); ``down``
stops exactly those groups, the processes a service started included (PPO's environment subprocesses ignore
SIGTERM), and only while the recorded pid is still the process that was started.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from dexfactory.settings import Settings
from pydantic import SecretStr

from services import seaweedfs
from services.ports import free_port as free_port
from services.ports import wait_until_listening as wait_until_listening

REPO_ROOT = Path(__file__).resolve().parents[1]
STATE_DIR = REPO_ROOT / ".dexfactory"
DEV_TENANT = "dev"
#: The store ``up`` gives the factory: s3://BUCKET/PREFIX on its SeaweedFS.
BUCKET, PREFIX = "dexfactory", "factory"
#: Services the others use: ``down`` stops them last.
INFRASTRUCTURE = frozenset({"s3", "redis"})


def settings_env(settings: Settings) -> dict[str, str]:
    """``DEXFACTORY_*`` variables that make a child process read these settings."""
    env: dict[str, str] = {}
    for name, value in settings.model_dump().items():
        if value is None:
            continue
        if hasattr(value, "get_secret_value"):  # SecretStr: the S3 secrets, the metrics token
            value = value.get_secret_value()
        env[f"DEXFACTORY_{name.upper()}"] = json.dumps(value) if isinstance(value, dict) else str(value)
    return env


def sim_env() -> dict[str, str]:
    """What simulating children need: the robot models from a local copy, where one exists (the loader
    downloads them otherwise). Their entry points choose headless rendering themselves."""
    env: dict[str, str] = {}
    menagerie = os.environ.get("MENAGERIE_ROOT") or str(REPO_ROOT.parent / "shared" / "menagerie")
    if Path(menagerie).is_dir():
        env["MENAGERIE_ROOT"] = menagerie
    return env


def moto_command(port: int) -> list[str]:
    """An in-memory S3 endpoint (moto_server) on loopback: this environment's, not a shim on PATH. What
    ``FaultStack`` and the benchmarks still start (their move to SeaweedFS is the rest of issue 31); ``make up``
    and the tests run SeaweedFS."""
    moto = str(Path(sys.executable).with_name("moto_server"))
    if not Path(moto).is_file():
        moto = shutil.which("moto_server") or "moto_server"
    return [moto, "-H", "127.0.0.1", "-p", str(port)]


def api_command(port: int, workers: int = 1) -> list[str]:
    """uvicorn serving the API factory; ``workers`` > 1 runs that many API processes on the one port."""
    return [sys.executable, "-m", "uvicorn", "--factory", "services.api.main:create_app",
            "--host", "127.0.0.1", "--port", str(port), "--no-access-log", "--workers", str(workers)]  # fmt: skip


def worker_command(queue: str = "sim") -> list[str]:
    return [sys.executable, "-m", "services.sim_worker", "--queue", queue]


def rl_worker_command() -> list[str]:
    return [sys.executable, "-m", "services.rl_trainer"]


def bc_worker_command() -> list[str]:
    return [sys.executable, "-m", "services.bc_trainer"]


@dataclass(frozen=True)
class Stopped:
    """One service ``stop`` ended: its name and pid, every process of its group seen meanwhile (the pid and
    what it started), and those still there after the SIGTERM grace period (``grace_s``), which took SIGKILL."""

    name: str
    pid: int
    pids: tuple[int, ...]
    killed: tuple[int, ...]
    grace_s: float

    def __str__(self) -> str:
        children = [p for p in self.pids if p != self.pid]
        return f"{self.name} (pid {self.pid}" + (f", its processes {_pid_list(children)})" if children else ")")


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
        """Names of the recorded services whose process group still has a live process."""
        groups = _process_groups()
        return sorted(path.stem for path, entry in self._entries().items() if _members(entry, groups))

    def stop(self, timeout_s: float = 15.0) -> list[Stopped]:
        """SIGTERM every recorded service's process group (workers finish their rollout or hand their task
        back), SIGKILL the groups that still have processes after ``timeout_s``, and forget the pid files.
        The services that use the others go first, then what they use (``INFRASTRUCTURE``: the S3 endpoint
        and Redis, which get ``seaweedfs.STOP_S`` at least: SeaweedFS needs about 16 s), so a stopping worker
        can still hand its task back. Returns what was stopped."""
        entries = self._entries()
        infrastructure = {p: e for p, e in entries.items() if p.stem in INFRASTRUCTURE}
        users = {p: e for p, e in entries.items() if p not in infrastructure}
        stopped = [*self._stop(users, timeout_s), *self._stop(infrastructure, max(timeout_s, seaweedfs.STOP_S))]
        for path in entries:
            path.unlink()
        return stopped

    def _stop(self, entries: dict[Path, dict[str, object]], timeout_s: float) -> list[Stopped]:
        groups = _process_groups()
        seen = {path: _members(entry, groups) for path, entry in entries.items()}
        seen = {path: pids for path, pids in seen.items() if pids}
        for path in seen:
            _signal_group(entries[path], signal.SIGTERM)
            _signal_group(entries[path], signal.SIGCONT)  # a paused (SIGSTOP) process takes SIGTERM once resumed
        left = self._wait_gone(entries, seen, timeout_s)
        for path in left:
            _signal_group(entries[path], signal.SIGKILL)
        self._wait_gone(entries, seen, timeout_s=5.0)
        return [
            Stopped(
                path.stem,
                int(str(entries[path]["pid"])),
                tuple(sorted(pids)),
                tuple(sorted(left.get(path, ()))),
                timeout_s,
            )
            for path, pids in seen.items()
        ]

    def _entries(self) -> dict[Path, dict[str, object]]:
        return {p: json.loads(p.read_text()) for p in sorted(self.pids.glob("*.json"))}

    @staticmethod
    def _wait_gone(
        entries: dict[Path, dict[str, object]], seen: dict[Path, set[int]], timeout_s: float
    ) -> dict[Path, set[int]]:
        """Poll until the groups in ``seen`` are empty or ``timeout_s`` passes, adding to ``seen`` what each
        group started meanwhile; returns the live processes of the groups not yet empty."""
        deadline = time.monotonic() + timeout_s
        while True:
            groups = _process_groups()
            left = {path: _members(entries[path], groups) for path in seen}
            left = {path: pids for path, pids in left.items() if pids}
            for path, pids in left.items():
                seen[path] |= pids
            if not left or time.monotonic() >= deadline:
                return left
            time.sleep(0.1)


def _pid_list(pids: list[int] | tuple[int, ...]) -> str:
    return ", ".join(map(str, pids))


def _process_groups() -> dict[int, set[int]]:
    """Live (not zombie) processes by process group id, from /proc."""
    groups: dict[int, set[int]] = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit() and (fields := _stat(int(proc.name))) is not None and fields[0] != "Z":
            groups.setdefault(int(fields[2]), set()).add(int(proc.name))
    return groups


def _members(entry: dict[str, object], groups: dict[int, set[int]]) -> set[int]:
    """Live processes of the group a recorded service leads (its pid is the group id), itself included.

    Empty when the pid now names another process (a different start time): the kernel hands out a pid again
    only once no process and no group uses it, so the service's group was empty by then. While the leader is
    gone but processes it started remain, the group keeps its id, and they are still the service's."""
    pid = int(str(entry["pid"]))
    fields = _stat(pid)
    if fields is not None and fields[19] != entry["started"]:
        return set()
    return groups.get(pid, set())


def _signal_group(entry: dict[str, object], sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError):  # the group emptied meanwhile
        os.killpg(int(str(entry["pid"])), sig)


def _stat(pid: int) -> list[str] | None:
    """/proc/<pid>/stat fields after the command name (state is [0], process group [2], start time [19])."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _start_time(pid: int) -> str | None:
    fields = _stat(pid)
    return fields[19] if fields else None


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
    # The services' identity (read and write in the bucket) and the presign identity (reads the datasets' files).
    services, presign = seaweedfs.services_identity(BUCKET), seaweedfs.presign_identity(BUCKET, PREFIX)
    s3 = seaweedfs.SeaweedFS(state_dir / "s3", [services, presign], s3_port, log=group.logs / "s3.log")
    s3.wait_ready(group.start("s3", s3.command(), seaweedfs.ENV))
    key = dev_api_key(state_dir)
    settings = Settings(
        store_uri=f"s3://{BUCKET}/{PREFIX}",
        s3_endpoint=s3.endpoint,
        s3_access_key=services.access_key,
        s3_secret_key=SecretStr(services.secret_key),
        s3_presign_access_key=presign.access_key,
        s3_presign_secret_key=SecretStr(presign.secret_key),
        redis_url=redis_url,
        api_keys={key: DEV_TENANT},
    )
    env = {**settings_env(settings), **sim_env()}
    group.start("api", api_command(api_port), env)
    for i in range(workers):
        group.start(f"sim-worker-{i}", worker_command("sim"), env)
    group.start("rl-worker", rl_worker_command(), env)
    group.start("bc-worker", bc_worker_command(), env)
    wait_until_listening(api_port)
    print(
        f"dexfactory is up: API http://127.0.0.1:{api_port} (docs at /docs), {workers} sim worker(s), "
        "1 rl worker, 1 bc worker"
    )
    print(f"development API key (tenant {DEV_TENANT!r}, also in {state_dir / 'dev-api-key'}):")
    print(f"  {key}")
    print(f"  curl -H 'Authorization: Bearer {key}' http://127.0.0.1:{api_port}/jobs")
    print(f"S3 on {s3.endpoint} (SeaweedFS; its data and identities in {s3.folder})")
    print(f"logs in {group.logs}; stop with `make down`")


class TcpProxy:
    """A TCP forwarder on loopback that can be switched off and on: in front of the S3 endpoint it makes the
    endpoint unreachable (new connections refused, open ones reset) without losing what the endpoint holds
    (moto_server keeps its objects in memory). For fault tests and ``bench/faults.py``."""

    def __init__(self, upstream_port: int, port: int | None = None, host: str = "127.0.0.1") -> None:
        self.host, self.upstream_port = host, upstream_port
        self.port = port or free_port(host)
        self._lock = threading.Lock()
        self._conns: set[socket.socket] = set()
        self._listener: socket.socket | None = None
        self.up()

    def up(self) -> None:
        with self._lock:
            if self._listener is not None:
                return
            listener = socket.socket()
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((self.host, self.port))
            listener.listen(64)
            self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), name="proxy-accept", daemon=True).start()

    def down(self) -> None:
        """Refuse new connections and reset the open ones, until ``up``."""
        with self._lock:
            listener, self._listener = self._listener, None
            conns, self._conns = self._conns, set()
        if listener is not None:
            with contextlib.suppress(OSError):
                listener.shutdown(socket.SHUT_RDWR)
            listener.close()
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
                conn.close()

    def close(self) -> None:
        self.down()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:  # switched off
                return
            try:
                upstream = socket.create_connection((self.host, self.upstream_port), timeout=5)
                upstream.settimeout(None)
            except OSError:
                client.close()
                continue
            with self._lock:
                if self._listener is not listener:
                    client.close()
                    upstream.close()
                    return
                self._conns |= {client, upstream}
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), name="proxy-pump", daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for conn in (source, sink):
                with contextlib.suppress(OSError):
                    conn.shutdown(socket.SHUT_RDWR)
            with self._lock:
                self._conns -= {source, sink}


def descendants(pids: set[int]) -> set[int]:
    """Every live process whose parent chain leads to one of ``pids`` (``pids`` not included)."""
    parents: dict[int, int] = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit() and (fields := _stat(int(proc.name))) is not None and fields[0] != "Z":
            parents[int(proc.name)] = int(fields[1])
    found: set[int] = set()
    frontier = set(pids)
    while frontier:
        frontier = {pid for pid, parent in parents.items() if parent in frontier and pid not in found}
        found |= frontier
    return found


class FaultStack:
    """The stack as ``up`` starts it (Redis, S3, the API, sim workers, an rl and a bc worker; S3 is moto_server
    here still, in memory, until the store's own faults come to ``bench/faults.py``: issue 31), each a
    process group, on ports of its own and a Redis server of its own (so it can be killed and restarted
    without touching anyone else's), with the S3 endpoint behind a ``TcpProxy`` that can be switched off.
    Services can be killed, stopped and started again by name. For fault tests and ``bench/faults.py``."""

    def __init__(
        self, state_dir: Path, *, workers: int = 2, rl_worker: bool = False, bc_worker: bool = False,
        **settings: Any,
    ) -> None:  # fmt: skip
        self.group = ProcessGroup(state_dir)
        self.redis_port, self.s3_port, self.api_port = free_port(), free_port(), free_port()
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.argv: dict[str, tuple[list[str], dict[str, str]]] = {}
        self.seen: dict[int, str | None] = {}  # every process a service had (pid: start time): none may survive
        self.key = "dxf-fault-" + secrets.token_urlsafe(12)
        self.tenant = DEV_TENANT
        self._start("redis", self._redis_argv(), {})
        wait_until_listening(self.redis_port)
        self._start("s3", moto_command(self.s3_port), {})
        wait_until_listening(self.s3_port)
        self.proxy = TcpProxy(self.s3_port)
        self.settings = Settings(
            **{
                "store_uri": "s3://dexfactory/factory",
                "s3_endpoint": f"127.0.0.1:{self.proxy.port}",
                "redis_url": f"redis://127.0.0.1:{self.redis_port}/0",
                "api_keys": {self.key: self.tenant},
                "sweep_interval_s": 1.0,
                **settings,
            }
        )
        self.env = {**settings_env(self.settings), **sim_env()}
        self._start("api", api_command(self.api_port), self.env)
        for i in range(workers):
            self._start(f"sim-worker-{i}", worker_command("sim"), self.env)
        if rl_worker:
            self._start("rl-worker", rl_worker_command(), self.env)
        if bc_worker:
            self._start("bc-worker", bc_worker_command(), self.env)
        wait_until_listening(self.api_port)

    @property
    def api_url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    def _redis_argv(self) -> list[str]:
        server = shutil.which("redis-server") or "redis-server"
        return [server, "--port", str(self.redis_port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]

    def _start(self, name: str, argv: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        proc = self.group.start(name, argv, env)
        self.procs[name], self.argv[name] = proc, (argv, env)
        self._see({proc.pid})
        return proc

    def _see(self, pids: set[int]) -> None:
        for pid in pids - self.seen.keys():
            self.seen[pid] = _start_time(pid)

    def start(self, name: str) -> subprocess.Popen[bytes]:
        """Start a service again with its command line and environment (after ``kill``)."""
        argv, env = self.argv[name]
        proc = self._start(name, argv, env)
        if name == "redis":
            wait_until_listening(self.redis_port)
        elif name == "api":
            wait_until_listening(self.api_port)
        return proc

    def kill(self, name: str, sig: signal.Signals = signal.SIGKILL, wait_s: float = 30.0) -> float:
        """Send ``sig`` to the service's process group and wait for its process to end; returns seconds
        until it ended."""
        proc = self.procs[name]
        self.track()
        t0 = time.monotonic()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        proc.wait(timeout=wait_s)
        return time.monotonic() - t0

    def pid_of(self, name: str) -> int:
        return self.procs[name].pid

    def track(self) -> None:
        """Note every process the services have now (their children included)."""
        groups = _process_groups()
        for proc in self.procs.values():
            self._see(groups.get(proc.pid, set()) | descendants({proc.pid}))

    def stop(self, timeout_s: float = 15.0) -> list[Stopped]:
        self.track()
        try:
            return self.group.stop(timeout_s)
        finally:
            self.proxy.close()

    def survivors(self) -> set[int]:
        """Processes this stack ever had that are still alive (after ``stop``: none). A pid the kernel has
        given to another process since (another start time) is not one of them."""
        return {
            pid
            for pid, started in self.seen.items()
            if (fields := _stat(pid)) is not None and fields[0] != "Z" and fields[19] == started
        }


def down(state_dir: Path = STATE_DIR, timeout_s: float = 15.0) -> None:
    """Stop what ``up`` started; print each service with its processes, and which of them needed SIGKILL."""
    stopped = ProcessGroup(state_dir).stop(timeout_s)
    if not stopped:
        print("nothing was running")
    else:
        print(f"stopped {', '.join(map(str, stopped))}")
    for service in stopped:
        if service.killed:
            print(f"  {service.name}: SIGKILL after {service.grace_s:g} s for pid(s) {_pid_list(service.killed)}")
    seaweedfs.stopped(state_dir / "s3")  # its sockets in /tmp; nothing left on its ports


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="the dexfactory stack as local processes")
    sub = parser.add_subparsers(dest="command", required=True)
    start = sub.add_parser("up", help="start Redis (unless running), S3 (SeaweedFS), the API and the workers")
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
