"""The whole factory as processes: the API under uvicorn and two sim workers, real Redis and S3.
A job of 16 trajectories goes in over HTTP; a dataset of 16 accepted episodes comes out, downloadable at its
URLs."""

import hashlib
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from dexfactory.datasets import open as open_dataset
from dexfactory.settings import Settings
from dexfactory_sdk import Client
from redis import Redis

from services.local_stack import ProcessGroup, api_command, settings_env, sim_env, wait_until_listening, worker_command
from tests.conftest import free_port
from tests.services.conftest import KEYS, auth, job_body

pytestmark = pytest.mark.slow


@pytest.fixture
def factory(settings: Settings, tmp_path: Path) -> Iterator[httpx.Client]:
    """The API and two sim workers as processes; everything started is stopped (and checked stopped)
    afterwards."""
    group = ProcessGroup(tmp_path / "state")
    env = {**settings_env(settings), **sim_env()}
    port = free_port()
    try:
        group.start("api", api_command(port), env)
        for i in range(2):
            group.start(f"sim-worker-{i}", worker_command("sim"), env)
        wait_until_listening(port)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            yield client
    finally:
        group.stop()
        assert group.running() == []


def wait_for(client: httpx.Client, job_id: str, timeout_s: float = 240) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    seen_running = False
    while time.monotonic() < deadline:
        job: dict[str, Any] = client.get(f"/jobs/{job_id}", headers=auth()).json()
        seen_running |= job["state"] == "running" and job["progress"]["accepted"] < 16
        if job["state"] in {"succeeded", "failed", "cancelled"}:
            job["seen_running"] = seen_running
            return job
        time.sleep(0.5)
    raise TimeoutError(f"job {job_id} still {job['state']} after {timeout_s} s: {job['progress']}")


def test_a_job_becomes_a_downloadable_dataset(factory: httpx.Client, redis_db: Redis, tmp_path: Path) -> None:
    response = factory.post("/jobs", json=job_body(num_trajectories=16, shard_size=4), headers=auth())
    assert response.status_code == 202, response.text
    job = wait_for(factory, response.json()["job_id"])
    assert job["state"] == "succeeded", job["errors"]
    assert job["seen_running"]  # progress was live while the shards ran
    progress = job["progress"]
    assert (progress["shards_done"], progress["accepted"], progress["target"]) == (4, 16, 16)
    assert progress["attempted"] >= 16 and progress["rate_per_s"] > 0 and progress["eta_s"] == 0
    assert job["result"] == {**job["result"], "dataset_id": "grasps", "dataset_episodes": 16, "accepted": 16}

    manifest = factory.get("/datasets/grasps", headers=auth()).json()
    assert manifest["info"]["total_episodes"] == manifest["counts"]["episodes"] == manifest["counts"]["accepted"] == 16
    assert manifest["counts"]["attempted"] == progress["attempted"]
    assert [j["job_id"] for j in manifest["jobs"]] == [job["job_id"]]
    assert manifest["jobs"][0]["episodes"] == [0, 16]

    files = factory.get("/datasets/grasps/files", headers=auth()).json()["files"]
    assert {f["path"] for f in files} == {*manifest["files"], "manifest.json"}
    for file in files:
        body = httpx.get(file["url"], timeout=30)  # no credentials: the URL is presigned
        assert body.status_code == 200 and len(body.content) == file["size"], file["path"]
        if file["sha256"] is not None:
            assert hashlib.sha256(body.content).hexdigest() == file["sha256"], file["path"]

    listed = factory.get("/datasets", headers=auth()).json()["items"]
    assert [(d["dataset_id"], d["episodes"]) for d in listed] == [("grasps", 16)]
    assert factory.get("/datasets/grasps", headers=auth("beta")).status_code == 404

    # The SDK downloads the same files (hash-checked) into a folder the dataset reader opens.
    sdk = Client(str(factory.base_url), KEYS["alpha"])
    folder = sdk.download_dataset("grasps", tmp_path / "grasps")
    dataset = open_dataset(folder)
    assert dataset.num_episodes == 16 and len(dataset.episodes) == 16

    # Losing Redis loses no finished work: the record carries the outcome.
    redis_db.flushdb()
    after = factory.get(f"/jobs/{job['job_id']}", headers=auth()).json()
    assert after["state"] == "succeeded" and after["progress"]["accepted"] == 16


def test_a_killed_worker_and_a_flushed_redis_lose_nothing(settings: Settings, redis_db: Redis, tmp_path: Path) -> None:
    """A sim worker SIGKILLed mid-shard, then Redis flushed mid-job: the killed shard runs again within
    seconds, the sweep queues again what Redis lost, and the job ends with exactly the episodes asked for."""
    group = ProcessGroup(tmp_path / "state")
    env = {**settings_env(settings.model_copy(update={"sweep_interval_s": 1.0})), **sim_env()}
    port = free_port()
    try:
        group.start("api", api_command(port), env)
        doomed = group.start("sim-worker-0", worker_command("sim"), env)
        group.start("sim-worker-1", worker_command("sim"), env)
        wait_until_listening(port)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            body = job_body(num_trajectories=8, shard_size=2, dataset={"id": "faults"})
            job_id = client.post("/jobs", json=body, headers=auth()).json()["job_id"]
            progress = wait_until(client, job_id, lambda p: p["shards_running"] == 2)
            doomed.kill()  # SIGKILL mid-shard: no cleanup, its shard's heartbeat simply stops
            killed_at = time.monotonic()
            progress = wait_until(client, job_id, lambda p: p["shard_tries"] > progress["shard_tries"])
            assert time.monotonic() - killed_at < 30  # its shard runs again within seconds, not minutes
            wait_until(client, job_id, lambda p: p["shards_done"] >= 1)
            redis_db.flushdb()  # queues, progress, heartbeats: all gone
            job = wait_for(client, job_id)
            assert job["state"] == "succeeded", job["errors"]
            assert (job["result"]["accepted"], job["result"]["dataset_episodes"]) == (8, 8)
            folder = Client(str(client.base_url), KEYS["alpha"]).download_dataset("faults", tmp_path / "faults")
        episodes = open_dataset(folder).episodes
        assert len(episodes) == 8 and episodes["slot"].is_unique  # no shard's episodes twice
    finally:
        group.stop()
        assert group.running() == []


def wait_until(client: httpx.Client, job_id: str, done: Any, timeout_s: float = 120) -> dict[str, Any]:
    """The job's progress once ``done(progress)`` holds."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        progress: dict[str, Any] = client.get(f"/jobs/{job_id}", headers=auth()).json()["progress"]
        if done(progress):
            return progress
        time.sleep(0.2)
    raise TimeoutError(f"job {job_id}: progress {progress} after {timeout_s} s")
