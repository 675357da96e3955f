"""The product's whole loop through the API, with the workers in-process on real Redis and S3: a generation
job makes a dataset, a BC run trains a vision policy on it, and a closed-loop evaluation runs that policy."""

from typing import Any

import pytest
from dexfactory.settings import Settings
from fastapi.testclient import TestClient
from redis import Redis
from rq import SimpleWorker

from tests.services.conftest import auth, job_body

pytestmark = pytest.mark.slow

BOX = {"a1": 0.045, "a2": 0.02, "a3": 0.05, "eps1": 0.1, "eps2": 0.1}


def drain(redis: Redis, queue: str) -> None:
    SimpleWorker([queue], connection=redis).work(burst=True)


def test_a_dataset_trains_a_bc_policy_that_an_evaluation_runs(
    worker_settings: Settings, client: TestClient, redis_db: Redis
) -> None:
    job = client.post(
        "/jobs",
        json=job_body(num_trajectories=2, shard_size=2, policy="reference", render={"width": 32, "height": 32}),
        headers=auth(),
    ).json()
    drain(redis_db, "sim")
    assert client.get(f"/jobs/{job['job_id']}", headers=auth()).json()["state"] == "succeeded"

    bc_body: dict[str, Any] = {
        "datasets": [{"id": "grasps"}],
        "inputs": {"image_size": 32, "crop": 28},
        "model": {"encoder_channels": [8, 16], "keypoints": 8, "hidden": [32]},
        "optimisation": {"batch_size": 16, "epochs": 1, "validation_fraction": 0.0},
    }
    created = client.post("/bc-runs", json=bc_body, headers=auth())
    assert created.status_code == 202, created.text
    run_id = created.json()["run_id"]
    drain(redis_db, "bc")
    run = client.get(f"/bc-runs/{run_id}", headers=auth()).json()
    assert run["status"] == "succeeded", run["error"]
    assert run["checkpoint"]["sha256"] and [m["dataset_id"] for m in run["manifests"]] == ["grasps"]
    assert run["curves"] and run["curves"][-1]["train_loss"] > 0

    evaluation = {
        "policy": {"kind": "bc", "id": run_id},
        "objects": [{"name": "orange_box", "group": "ID", "shape": BOX, "rgb": [1.0, 0.5, 0.05], "density_kg_m3": 400}],
        "domain": "heldout",
        "trials_per_object": 1,
        "seed": 0,
    }
    queued = client.post("/evaluations", json=evaluation, headers=auth())
    assert queued.status_code == 202, queued.text
    drain(redis_db, "bc")
    evaluation_id = queued.json()["evaluation_id"]
    assert client.get(f"/bc-runs/{run_id}", headers=auth()).json()["evaluations"] == [evaluation_id]
    done = client.get(f"/evaluations/{evaluation_id}", headers=auth()).json()
    assert done["status"] == "succeeded", done.get("error")
    (result,) = done["results"]["objects"]
    assert (
        result["name"] == "orange_box"
        and result["trials"] == 1
        and result["table"].startswith(f"{result['successes']}/1")
    )
