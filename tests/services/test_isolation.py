"""Tenant isolation, generated from the app's route table: tenant beta calls every operation against tenant
alpha's resources of each kind (jobs, datasets, policies, BC runs, evaluations) and hears exactly what it
hears for an id nobody has — a 404 for a path that names the resource (never a 403, never a 200), the same
422 for a body that refers to it (generating or evaluating with alpha's policy or BC run, continuing alpha's
BC run, mixing alpha's dataset, importing from alpha's objects or into alpha's dataset id). Alpha itself
gets a real answer from the same calls, so the 404s are not an empty store's.

Every operation of the app is in one of the tables below, or it is a plain GET (or a POST without a body) whose
path parameters all name a resource kind this file seeds; a new route that is neither fails
``test_every_route_is_exercised``, so no route can be added without its isolation case. A policy without an
owner is nobody's: neither tenant may generate or evaluate with it (only ``default``/``reference`` are
everyone's).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from dexfactory.bc.domains import VisualDomain
from dexfactory.bc.evaluation_record import evaluation_key, strip_key
from dexfactory.bc.record import BCRunRecord, bc_run_key
from dexfactory.bc.spec import BCRunSpec
from dexfactory.datasets import layout
from dexfactory.objects.record import OBJECTS, ObjectRecord
from dexfactory.rl.policy_record import PolicyRecord, policy_record_key
from dexfactory.rl.spec import TrainingSpec
from dexfactory.settings import Settings
from dexfactory.skill.version import REFERENCE_SKILL_VERSION
from dexfactory.storage import S3Store
from fastapi.routing import APIRoute, iter_route_contexts
from fastapi.testclient import TestClient
from httpx import Response

from tests.services.conftest import REDIS_URL, auth, job_body

DATA_FILE = "data/chunk-000/file-000.parquet"
POLICY = "pol-a1a1a1a1a1a1-a1a1a1a1"
OWNERLESS = "pol-0000000000aa-00000000"
BC_RUN = "bc-a1a1a1a1a1a1-a1a1a1a1"
OBJECT = "obj-a1a1a1a1a1a1-a1a1a1a1"
BOX = {"a1": 0.045, "a2": 0.02, "a3": 0.05, "eps1": 0.1, "eps2": 0.1}

#: Ids of the right form that no tenant has: what beta must not be able to tell alpha's resources from.
NOBODYS = {
    "job": "job-999999999999-99999999",
    "dataset": "nobodys",
    "policy": "pol-999999999999-99999999",
    "bc_run": "bc-999999999999-99999999",
    "evaluation": "eval-999999999999-99999999",
    "object": "obj-999999999999-99999999",
}
#: Path parameter → the resource kind it names.
PARAM_KINDS = {
    "job_id": "job",
    "dataset_id": "dataset",
    "policy_id": "policy",
    "run_id": "bc_run",
    "evaluation_id": "evaluation",
    "object_id": "object",
}
#: Path parameters that pick something inside the resource: a value alpha's resource has.
INNER = {"path": DATA_FILE, "object_index": "0"}


@dataclass
class World:
    """Alpha's resources, one of each kind, as its own requests and the workers leave them."""

    client: TestClient
    store: S3Store
    ids: dict[str, str]

    def manifest(self) -> bytes:
        return self.store.get_bytes(
            layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps")) + "manifest.json"
        )


def api_routes(app: Any) -> list[tuple[str, str, APIRoute]]:
    found = []
    for context in iter_route_contexts(app.routes):
        route = context.original_route
        if isinstance(route, APIRoute):
            found.extend((method, str(context.path_format), route) for method in sorted(route.methods))
    return found


def _table_app() -> Any:
    from services.api.main import create_app

    return create_app(Settings(store_uri="/nonexistent/never-opened", redis_url=REDIS_URL))


ROUTES = api_routes(_table_app())


# ------------------------------------------------------------------------------------------------ the world
@pytest.fixture
def world(client: TestClient, s3_store: S3Store) -> World:
    job = client.post("/jobs", json=job_body(policy="reference"), headers=auth("alpha"))
    assert job.status_code == 202, job.text
    job_id = job.json()["job_id"]

    prefix = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps"))
    s3_store.put_bytes(prefix + DATA_FILE, b"rows")
    s3_store.put_json(
        prefix + "manifest.json",
        {"dataset_id": "alpha/grasps", "kind": "accepted", "created_at": "2026-01-01T00:00:00Z",
         "updated_at": "2026-01-01T00:00:00Z", "code_version": "test", "info": {"total_episodes": 1},
         "counts": {"episodes": 1}, "policies": ["reference"], "cameras": [], "tasks": ["t"],
         "jobs": [{"job_id": job_id}], "files": {DATA_FILE: {"sha256": "x", "size": 4}}},
    )  # fmt: skip
    s3_store.put_json(
        layout.tenant_marker_key("alpha", "datasets", "grasps"),
        {"dataset_id": "grasps", "episodes": 1, "frames": 9, "yield": 0.5, "jobs": [],
         "created_at": "2026-01-01T00:00:00Z", "updated_at": "2026-01-01T00:00:00Z"},
    )  # fmt: skip

    for policy_id, tenant in ((POLICY, "alpha"), (OWNERLESS, None)):  # trained, as the rl trainer leaves them
        record = PolicyRecord.model_validate(
            {"policy_id": policy_id, "tenant": tenant, "status": "succeeded", "spec": TrainingSpec(),
             "created_at": "2026-01-01T00:00:00Z", "reference_skill_version": REFERENCE_SKILL_VERSION,
             "checkpoint": {"key": f"policies/{policy_id}/checkpoints/0000000001.zip", "sha256": "0" * 64}}
        )  # fmt: skip
        s3_store.put_json(policy_record_key(policy_id), record.model_dump(mode="json"))
    s3_store.put_json(layout.tenant_marker_key("alpha", "policies", POLICY), {"policy_id": POLICY})

    run = BCRunRecord.model_validate(
        {"run_id": BC_RUN, "tenant": "alpha", "status": "succeeded", "created_at": "2026-01-01T00:00:00Z",
         "spec": BCRunSpec.model_validate({"datasets": [{"id": "grasps"}]}),
         "checkpoint": {"key": f"bc-runs/{BC_RUN}/policy.pt", "sha256": "0" * 64, "size": 1}}
    )  # fmt: skip
    s3_store.put_json(bc_run_key(BC_RUN), run.model_dump(mode="json"))
    s3_store.put_json(layout.tenant_marker_key("alpha", "bc-runs", BC_RUN), {"run_id": BC_RUN})

    evaluation = client.post("/evaluations", json=evaluation_body({"kind": "reference"}), headers=auth("alpha"))
    assert evaluation.status_code == 202, evaluation.text
    evaluation_id = evaluation.json()["evaluation_id"]
    record = s3_store.get_json(evaluation_key(evaluation_id))  # as the worker leaves it: results and a strip
    strip = strip_key(evaluation_id, "orange_box")
    s3_store.put_bytes(strip, b"\x89PNG\r\n\x1a\n")
    table = {"successes": 1, "trials": 2, "table": "1/2 (50%)"}
    record.update(
        status="succeeded",
        results={"objects": [{"name": "orange_box", "group": "ID", **table, "strip": strip}],
                 "groups": {"ID": table}, "domain": VisualDomain().model_dump(mode="json")},
    )  # fmt: skip
    s3_store.put_json(evaluation_key(evaluation_id), record)

    obj = ObjectRecord.model_validate(  # imported, as the sim worker leaves it
        {"object_id": OBJECT, "tenant": "alpha", "status": "succeeded", "name": "mug", "filename": "mug.stl",
         "format": "stl", "kind": "mesh", "content_sha256": "0" * 64, "size_bytes": 4, "properties": {},
         "created_at": "2026-01-01T00:00:00Z", "model_id": "0" * 16, "source_key": "object-content/0/source.stl",
         "model_key": "object-content/0/m/model.npz", "pictures_key": "object-content/0/m/pictures.png",
         "results": {"extents_m": [0.1, 0.1, 0.1], "volume_m3": 1e-4, "mass_kg": 0.1, "density_kg_m3": 1000.0,
                     "watertight": True, "repairs": [], "collision": None, "rest_poses": 1, "import_s": 1.0,
                     "superquadric": {"shape": BOX, "centre_m": [0, 0, 0], "rotation": np.eye(3).tolist(),
                                      "rms_error_m": 0.001, "points": 3000}}}
    )  # fmt: skip
    OBJECTS.write(s3_store, obj)
    s3_store.put_bytes(obj.pictures_key, b"\x89PNG\r\n\x1a\n")
    s3_store.put_json(layout.tenant_marker_key("alpha", OBJECTS.folder, OBJECT), {"object_id": OBJECT})

    ids = {"job": job_id, "dataset": "grasps", "policy": POLICY, "bc_run": BC_RUN, "evaluation": evaluation_id,
           "object": OBJECT}  # fmt: skip
    return World(client, s3_store, ids)


def evaluation_body(policy: dict[str, Any]) -> dict[str, Any]:
    return {
        "policy": policy,
        "objects": [{"name": "orange_box", "group": "ID", "shape": BOX, "rgb": [1.0, 0.5, 0.05], "density_kg_m3": 400}],
        "domain": "heldout",
        "trials_per_object": 2,
        "seed": 0,
    }


# ----------------------------------------------------------------------------------------------- the checks
def as_nobodys(response: Response, real: str, fake: str) -> str:
    return response.text.replace(real, fake)


def indistinguishable(theirs: Response, nobodys: Response, real: str, fake: str, status: int) -> None:
    """Beta's answer about alpha's resource is the answer about an id nobody has: same status, same body."""
    assert theirs.status_code == status, theirs.text
    assert nobodys.status_code == status, nobodys.text
    assert as_nobodys(theirs, real, fake) == nobodys.text


def path_case(w: World, method: str, path: str, route: APIRoute) -> None:
    """A route whose path names resources: beta with alpha's ids is a 404 like beta with nobody's ids."""
    names = [p.name for p in route.dependant.path_params]
    theirs = nobodys = path
    kinds = [PARAM_KINDS[n] for n in names if n in PARAM_KINDS]
    for name in names:
        if name in PARAM_KINDS:
            theirs = theirs.replace("{" + name + "}", w.ids[PARAM_KINDS[name]])
            nobodys = nobodys.replace("{" + name + "}", NOBODYS[PARAM_KINDS[name]])
        else:
            theirs = theirs.replace("{" + name + "}", INNER[name])
            nobodys = nobodys.replace("{" + name + "}", INNER[name])
    before = w.manifest()
    beta = w.client.request(method, theirs, headers=auth("beta"))
    fake = w.client.request(method, nobodys, headers=auth("beta"))
    assert beta.status_code == 404, f"{method} {theirs} as beta: {beta.status_code} {beta.text}"
    text = beta.text
    for kind in kinds:
        text = text.replace(w.ids[kind], NOBODYS[kind])
    assert text == fake.text, f"{method} {path}: beta can tell alpha's resource from a missing one"
    assert w.manifest() == before
    # The control: alpha's resource is there (seen, not deleted: the other cases still need it).
    own = w.client.request("GET" if method == "DELETE" else method, theirs, headers=auth("alpha"))
    assert own.status_code != 404, f"{method} {theirs} as alpha: {own.text}"
    if method == "GET" and route.path_format.endswith("/jobs/{job_id}"):
        assert own.json()["state"] == "queued"  # beta's cancel did not reach it


def list_case(kind: str) -> Callable[[World], None]:
    def check(w: World) -> None:
        path = {"job": "/jobs", "dataset": "/datasets", "policy": "/policies", "bc_run": "/bc-runs",
                "evaluation": "/evaluations", "object": "/objects"}[kind]  # fmt: skip
        beta = w.client.get(path, headers=auth("beta"))
        assert beta.status_code == 200 and beta.json()["items"] == []
        after = w.client.get(path, params={"cursor": w.ids[kind]}, headers=auth("beta"))  # a cursor of alpha's id
        assert after.status_code == 200 and after.json()["items"] == [], after.text
        alpha = w.client.get(path, headers=auth("alpha"))
        assert alpha.status_code == 200 and w.ids[kind] in alpha.text
        if kind == "policy":
            assert OWNERLESS not in alpha.text

    return check


def create_job_case(w: World) -> None:
    def post(tenant: str, policy: str) -> Response:
        return w.client.post("/jobs", json=job_body(policy=policy, dataset={"id": "other"}), headers=auth(tenant))

    indistinguishable(post("beta", POLICY), post("beta", NOBODYS["policy"]), POLICY, NOBODYS["policy"], 422)
    for tenant in ("alpha", "beta"):  # nobody's policy is nobody's to use
        indistinguishable(post(tenant, OWNERLESS), post(tenant, NOBODYS["policy"]), OWNERLESS, NOBODYS["policy"], 422)
    assert post("alpha", POLICY).status_code == 202  # the control
    # Appending to "grasps" as beta is beta's own dataset of that name: alpha's is untouched.
    before = w.manifest()
    append = w.client.post("/jobs", json=job_body(dataset={"id": "grasps", "append": True}), headers=auth("beta"))
    assert append.status_code == 202 and w.manifest() == before
    # An Idempotency-Key is the tenant's own: the same key and body from beta is beta's new job, not alpha's.
    key = {"Idempotency-Key": "same-key"}
    mine = w.client.post("/jobs", json=job_body(dataset={"id": "k"}), headers={**auth("alpha"), **key})
    theirs = w.client.post("/jobs", json=job_body(dataset={"id": "k"}), headers={**auth("beta"), **key})
    assert mine.status_code == theirs.status_code == 202 and "Idempotent-Replayed" not in theirs.headers
    assert theirs.json()["job_id"] != mine.json()["job_id"]


def create_evaluation_case(w: World) -> None:
    def post(tenant: str, policy: dict[str, Any]) -> Response:
        return w.client.post("/evaluations", json=evaluation_body(policy), headers=auth(tenant))

    residual, bc = {"kind": "residual", "id": POLICY}, {"kind": "bc", "id": BC_RUN}
    fake_residual, fake_bc = {"kind": "residual", "id": NOBODYS["policy"]}, {"kind": "bc", "id": NOBODYS["bc_run"]}
    indistinguishable(post("beta", residual), post("beta", fake_residual), POLICY, NOBODYS["policy"], 422)
    indistinguishable(post("beta", bc), post("beta", fake_bc), BC_RUN, NOBODYS["bc_run"], 422)
    ownerless = {"kind": "residual", "id": OWNERLESS}
    for tenant in ("alpha", "beta"):
        indistinguishable(post(tenant, ownerless), post(tenant, fake_residual), OWNERLESS, NOBODYS["policy"], 422)
    assert post("alpha", residual).status_code == 202  # the control
    assert post("beta", {"kind": "residual", "id": "default"}).status_code == 202  # the shipped one is everyone's


def create_bc_run_case(w: World) -> None:
    def post(tenant: str, **body: Any) -> Response:
        return w.client.post("/bc-runs", json=body, headers=auth(tenant))

    # Mixing alpha's dataset.
    indistinguishable(
        post("beta", datasets=[{"id": "grasps"}]), post("beta", datasets=[{"id": NOBODYS["dataset"]}]),
        "grasps", NOBODYS["dataset"], 422,
    )  # fmt: skip
    # Continuing alpha's run (from a dataset of beta's own, so only init_from is wrong).
    prefix = layout.dataset_prefix(layout.tenant_dataset_id("beta", "grasps"))
    w.store.put_json(prefix + "manifest.json", json.loads(w.manifest()))
    mine = [{"id": "grasps"}]
    indistinguishable(
        post("beta", datasets=mine, init_from=BC_RUN), post("beta", datasets=mine, init_from=NOBODYS["bc_run"]),
        BC_RUN, NOBODYS["bc_run"], 422,
    )  # fmt: skip
    assert post("alpha", datasets=mine, init_from=BC_RUN).status_code == 202  # the control


def import_dataset_case(w: World) -> None:
    bucket, prefix = w.store.settings.bucket, w.store.settings.prefix.strip("/")
    before = w.manifest()
    # Alpha's dataset, read with the server's credentials through an s3:// source: refused, whatever the path.
    for source in (f"s3://{bucket}/{prefix}/datasets/alpha/grasps", f"s3://{bucket}/{prefix}", f"s3://{bucket}",
                   f"s3://{bucket}//{prefix}/./datasets/alpha/grasps"):  # fmt: skip
        response = w.client.post(
            "/datasets/import", json={"source": source, "dataset_id": "stolen"}, headers=auth("beta")
        )
        assert response.status_code == 422 and "factory's own store" in response.text, (source, response.text)

    # Into alpha's dataset id: the same answer as into an id nobody has (it would be beta's own dataset).
    def into(dataset_id: str) -> Response:
        body = {"source": f"s3://{bucket}-elsewhere/demos", "dataset_id": dataset_id}
        return w.client.post("/datasets/import", json=body, headers=auth("beta"))

    theirs, fake = into("grasps"), into(NOBODYS["dataset"])
    assert theirs.status_code == fake.status_code and theirs.status_code != 409
    assert theirs.text.replace("grasps", NOBODYS["dataset"]) == fake.text
    assert w.manifest() == before
    assert w.client.get("/datasets/grasps", headers=auth("beta")).status_code == 404
    assert w.client.get("/datasets/stolen", headers=auth("beta")).status_code == 404


def fit_object_distribution_case(w: World) -> None:
    def post(tenant: str, object_id: str) -> Response:
        return w.client.post("/objects/fit-distribution", json={"objects": [{"id": object_id}]}, headers=auth(tenant))

    indistinguishable(post("beta", OBJECT), post("beta", NOBODYS["object"]), OBJECT, NOBODYS["object"], 422)
    assert post("alpha", OBJECT).status_code == 200  # the control


def import_object_case(w: World) -> None:
    """An object's source may not be the factory's own store: alpha's files are out of beta's reach."""
    bucket, prefix = w.store.settings.bucket, w.store.settings.prefix.strip("/")
    for source in (f"s3://{bucket}/{prefix}/object-content/0/source.stl", f"s3://{bucket}/{prefix}/x.stl"):
        response = w.client.post("/objects/import", json={"source": source}, headers=auth("beta"))
        assert response.status_code == 422 and "factory's own store" in response.text, (source, response.text)


def no_resource(w: World) -> None:
    """The route names no resource (its body or query holds none): nothing to isolate."""


#: Operations without a resource in their path, each with what it does to show isolation.
CASES: dict[tuple[str, str], Callable[[World], None]] = {
    ("POST", "/jobs"): create_job_case,
    ("GET", "/jobs"): list_case("job"),
    ("GET", "/datasets"): list_case("dataset"),
    ("POST", "/datasets/import"): import_dataset_case,
    ("POST", "/policies"): no_resource,  # a TrainingSpec refers to nothing stored
    ("GET", "/policies"): list_case("policy"),
    ("POST", "/bc-runs"): create_bc_run_case,
    ("GET", "/bc-runs"): list_case("bc_run"),
    ("POST", "/evaluations"): create_evaluation_case,
    ("GET", "/evaluations"): list_case("evaluation"),
    ("POST", "/objects"): no_resource,  # an upload refers to nothing stored
    ("POST", "/objects/fit-distribution"): fit_object_distribution_case,
    ("POST", "/objects/import"): import_object_case,
    ("GET", "/objects"): list_case("object"),
    ("POST", "/previews/shapes"): no_resource,  # draws from a distribution in the body
    ("GET", "/healthz"): no_resource,
    ("GET", "/readyz"): no_resource,
    ("GET", "/metrics"): no_resource,
}


def exercise(method: str, path: str, route: APIRoute) -> Callable[[World], None] | None:
    """How this file exercises an operation; None when it does not know how."""
    if (method, path) in CASES:
        return CASES[method, path]
    names = [p.name for p in route.dependant.path_params]
    plain = method in ("GET", "DELETE") or (method == "POST" and route.body_field is None)
    known = all(n in PARAM_KINDS or n in INNER for n in names)
    if names and plain and known and any(n in PARAM_KINDS for n in names):
        return lambda w: path_case(w, method, path, route)
    return None


def test_every_route_is_exercised() -> None:
    missing = [f"{m} {p}" for m, p, route in ROUTES if exercise(m, p, route) is None]
    assert not missing, f"routes without an isolation case (add them to CASES or PARAM_KINDS): {missing}"
    assert len(ROUTES) >= 28
    with_resource = [p for m, p, route in ROUTES if any(n.name in PARAM_KINDS for n in route.dependant.path_params)]
    assert len(with_resource) >= 14


def _id(method: str, path: str) -> str:
    """A test id that is also a bucket name (the s3_store fixture names its bucket after the test's first
    50 characters: the index keeps them apart)."""
    return f"{method}{path}".lower().translate(str.maketrans("/_{}:", "-----")).strip("-").replace("--", "-")


@pytest.mark.parametrize(
    ("method", "path", "route"), ROUTES, ids=[f"{i:02d}-{_id(m, p)}" for i, (m, p, _) in enumerate(ROUTES)]
)
def test_route(world: World, method: str, path: str, route: APIRoute) -> None:
    case = exercise(method, path, route)
    if case is None:
        pytest.fail(f"{method} {path}: no isolation case")
    case(world)
