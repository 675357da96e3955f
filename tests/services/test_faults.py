"""Faults against the real stack (``services.local_stack.FaultStack``: processes as ``make up`` starts them,
with a Redis server and an S3 endpoint of their own, the endpoint behind a proxy that can be switched off):
an S3 outage, SIGTERM to a busy worker, Redis restarted empty, the API restarted, the rl worker killed mid-
training, and ``make down`` during a training. Each job must end with exactly the episodes it asked for, none
twice. (``test_end_to_end`` covers a SIGKILLed sim worker and a flushed Redis; ``bench/faults.py`` runs each
fault as repeated trials and checks the datasets byte for byte against a fault-free run.)"""

import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from dexfactory.datasets import open as open_dataset
from dexfactory.storage import S3Store, StorageError
from dexfactory_sdk import Client
from redis import Redis
from rq import Queue, Worker
from rq.job import Job

from services.local_stack import FaultStack, TcpProxy, descendants
from tests.conftest import S3Server

pytestmark = pytest.mark.faults  # minutes each: not in the default suite (make test-faults)

JOB = {"num_trajectories": 4, "shard_size": 2, "seed": 3, "render": {"width": 48, "height": 48}}
#: A PPO training that runs for minutes (two environment subprocesses) unless stopped.
TRAINING = {
    "total_timesteps": 200_000,
    "n_envs": 2,
    "eval_every_timesteps": 100_000,
    "eval_shapes": 2,
    "validation_shapes": 2,
}


@pytest.fixture
def make_stack(tmp_path: Path) -> Iterator[Callable[..., FaultStack]]:
    stacks: list[FaultStack] = []

    def make(**kwargs: Any) -> FaultStack:
        stack = FaultStack(tmp_path / f"state-{len(stacks)}", **kwargs)
        stacks.append(stack)
        return stack

    yield make
    for stack in stacks:
        stack.stop()
        assert stack.survivors() == set()


def api(stack: FaultStack) -> httpx.Client:
    return httpx.Client(base_url=stack.api_url, timeout=60, headers={"Authorization": f"Bearer {stack.key}"})


def submit(client: httpx.Client, dataset_id: str, **body: Any) -> str:
    response = client.post("/jobs", json={**JOB, "dataset": {"id": dataset_id}, **body})
    assert response.status_code == 202, response.text
    job_id: str = response.json()["job_id"]
    return job_id


def get(client: httpx.Client, path: str, timeout_s: float = 60) -> dict[str, Any]:
    """GET, waiting out an API that is restarting."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            response = client.get(path)
            if response.status_code == 200:
                body: dict[str, Any] = response.json()
                return body
        except httpx.HTTPError:
            if time.monotonic() > deadline:
                raise
        time.sleep(0.3)


def wait(client: httpx.Client, job_id: str, done: Callable[[dict[str, Any]], bool], timeout_s: float = 150) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = get(client, f"/jobs/{job_id}")
        if done(job):
            return job
        time.sleep(0.2)
    raise TimeoutError(f"job {job_id}: {job['state']} {job['progress']}")


def finished(client: httpx.Client, job_id: str) -> dict[str, Any]:
    job: dict[str, Any] = wait(client, job_id, lambda j: j["state"] in {"succeeded", "failed", "cancelled"})
    return job


def assert_exact(stack: FaultStack, job: dict[str, Any], dataset_id: str, tmp_path: Path, n: int = 4) -> None:
    """The job succeeded with exactly its ``n`` episodes, each slot once."""
    assert job["state"] == "succeeded", job["errors"]
    assert (job["result"]["accepted"], job["result"]["dataset_episodes"]) == (n, n)
    folder = Client(stack.api_url, stack.key).download_dataset(dataset_id, tmp_path / dataset_id)
    episodes = open_dataset(folder).episodes
    assert len(episodes) == n and episodes["slot"].is_unique


def busy_shard(stack: FaultStack, job_id: str, timeout_s: float = 120) -> tuple[str, str]:
    """(service name, RQ job id) of a sim worker running one of the job's shards."""
    redis = Redis.from_url(stack.settings.redis_url)
    names = {stack.pid_of(n): n for n in stack.procs if n.startswith("sim-worker")}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for worker in Worker.all(connection=redis):
            current = worker.get_current_job_id()
            if current and current.startswith(f"{job_id}-shard-") and worker.pid in names:
                return names[worker.pid], current
        time.sleep(0.1)
    raise TimeoutError(f"no worker ran a shard of {job_id}")


def test_s3_calls_retry_through_an_outage_and_a_refusal_is_not_retried(s3_server: S3Server) -> None:
    """The store's calls wait out an endpoint that refuses connections for 3 s; a 4xx fails at once."""
    proxy = TcpProxy(int(s3_server.endpoint.rsplit(":", 1)[1]))
    try:
        through = {"endpoint": f"127.0.0.1:{proxy.port}"}
        store = S3Store(s3_server.settings("t-outage", prefix="factory").model_copy(update=through))
        store.put_bytes("before", b"1")
        proxy.down()
        threading.Timer(3.0, proxy.up).start()
        t0 = time.monotonic()
        store.put_bytes("during", b"2")  # retried with backoff until the endpoint is back
        assert 2.5 < time.monotonic() - t0 < 20 and store.get_bytes("during") == b"2"
        no_bucket = S3Store(s3_server.settings("t-none").model_copy(update=through), create_bucket=False)
        t0 = time.monotonic()
        with pytest.raises(StorageError, match="NoSuchBucket"):
            no_bucket.put_bytes("x", b"3")
        assert time.monotonic() - t0 < 2
    finally:
        proxy.close()


def test_an_s3_outage_of_10_s_mid_job_loses_nothing(make_stack: Callable[..., FaultStack], tmp_path: Path) -> None:
    stack = make_stack(workers=1)
    with api(stack) as client:
        job_id = submit(client, "s3-outage")
        busy_shard(stack, job_id)
        time.sleep(1.0)
        stack.proxy.down()  # uploads, progress reads and records all fail to connect
        time.sleep(10.0)
        stack.proxy.up()
        assert_exact(stack, finished(client, job_id), "s3-outage", tmp_path)
        assert stack.procs["sim-worker-0"].poll() is None  # the worker rode it out


def test_sigterm_hands_the_shard_back_after_its_rollout(make_stack: Callable[..., FaultStack], tmp_path: Path) -> None:
    """``make down`` (SIGTERM) to a worker mid-shard: it exits after its current rollout, not after the
    shard, and the shard goes back to the queue with its retries as they were, for the next worker."""
    stack = make_stack(workers=1)
    redis = Redis.from_url(stack.settings.redis_url)
    with api(stack) as client:
        job_id = submit(client, "sigterm", num_trajectories=2)
        name, shard = busy_shard(stack, job_id)
        retries = Job.fetch(shard, connection=redis).retries_left
        exit_s = stack.kill(name, signal.SIGTERM, wait_s=60)
        assert stack.procs[name].returncode == 0 and exit_s < 30
        handed_back = Job.fetch(shard, connection=redis)
        assert handed_back.get_status() == "queued" and handed_back.retries_left == retries
        assert shard in Queue("sim", connection=redis).job_ids
        stack.start(name)
        assert_exact(stack, finished(client, job_id), "sigterm", tmp_path, n=2)


def test_redis_restarted_empty_mid_job(make_stack: Callable[..., FaultStack], tmp_path: Path) -> None:
    """Redis killed and started again with nothing in it while shards run: the workers reconnect, the sweep
    queues again what was lost, and no shard's episodes appear twice."""
    stack = make_stack(workers=2)
    with api(stack) as client:
        job_id = submit(client, "redis-restart", num_trajectories=6)
        wait(client, job_id, lambda j: j["progress"]["shards_done"] >= 1)
        stack.kill("redis")
        time.sleep(1.0)
        stack.start("redis")
        assert_exact(stack, finished(client, job_id), "redis-restart", tmp_path, n=6)
        assert all(stack.procs[n].poll() is None for n in ("sim-worker-0", "sim-worker-1"))  # none crashed


def test_the_api_restarted_mid_job_keeps_progress_and_result(
    make_stack: Callable[..., FaultStack], tmp_path: Path
) -> None:
    stack = make_stack(workers=1)
    with api(stack) as client:
        job_id = submit(client, "api-restart")
        before = wait(client, job_id, lambda j: j["progress"]["shards_done"] >= 1)["progress"]
        stack.kill("api")
        stack.start("api")
        after = get(client, f"/jobs/{job_id}")["progress"]
        assert all(after[k] >= before[k] for k in ("shards_done", "accepted", "attempted")), (before, after)
        job = finished(client, job_id)
        assert_exact(stack, job, "api-restart", tmp_path)
        stack.kill("api")
        stack.start("api")
        assert get(client, f"/jobs/{job_id}") == job


def running_training(client: httpx.Client, stack: FaultStack, timeout_s: float = 120) -> tuple[str, set[int]]:
    """A PPO training, once it steps its environments' subprocesses: (policy id, those processes)."""
    created = client.post("/policies", json=TRAINING)
    assert created.status_code == 202, created.text
    policy_id: str = created.json()["policy_id"]
    redis = Redis.from_url(stack.settings.redis_url)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        children = descendants({stack.pid_of("rl-worker")})
        meta = Job.fetch(f"{policy_id}-train", connection=redis).get_meta(refresh=True)
        if len(children) >= 2 and meta.get("progress", {}).get("timesteps", 0) > 0:  # PPO steps
            stack.track()
            return policy_id, children
        time.sleep(0.3)
    raise TimeoutError(f"training {policy_id} did not start")


def test_an_rl_worker_killed_mid_training_fails_the_run_within_a_minute(
    make_stack: Callable[..., FaultStack],
) -> None:
    stack = make_stack(workers=0, rl_worker=True)
    with api(stack) as client:
        policy_id, children = running_training(client, stack)
        stack.kill("rl-worker")  # SIGKILL to its group: the worker and PPO's subprocesses
        killed = time.monotonic()
        stack.start("rl-worker")  # a supervisor's restart; its sweep (any worker's) finds the lost run
        while (record := get(client, f"/policies/{policy_id}"))["status"] == "running":
            assert time.monotonic() - killed < 60, "still running a minute after its worker was killed"
            time.sleep(0.5)
        assert record["status"] == "failed" and "was lost (killed or crashed)" in record["error"]
        assert not any(Path(f"/proc/{pid}").exists() for pid in children)


def test_down_during_a_training_leaves_no_process_behind(make_stack: Callable[..., FaultStack]) -> None:
    """``make down``'s stop while PPO trains: the rl worker stops PPO at its next step, closes its
    environments and hands the training back (S3 and Redis are stopped after the workers, so it can), all
    within SIGTERM's grace: no group needs SIGKILL, and not one process the stack had is left."""
    stack = make_stack(workers=1, rl_worker=True)
    with api(stack) as client:
        _, children = running_training(client, stack)
    stopped = {s.name: s for s in stack.stop()}  # ProcessGroup.stop: what `make down` runs
    assert {name: s.killed for name, s in stopped.items() if s.killed} == {}
    assert children <= set(stopped["rl-worker"].pids)
    assert stack.survivors() == set()
    log = (stack.group.logs / "rl-worker.log").read_text()
    assert "handed back to queue rl" in log
