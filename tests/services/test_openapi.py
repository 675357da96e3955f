"""The committed OpenAPI document is the app's, and it reads well as a generated client."""

import json

from services.api.export_openapi import DEFAULT_PATH, openapi_document, render

EXPECTED_OPERATIONS = {
    ("post", "/jobs"): ("create_job", "jobs"),
    ("get", "/jobs"): ("list_jobs", "jobs"),
    ("get", "/jobs/{job_id}"): ("get_job", "jobs"),
    ("post", "/jobs/{job_id}/cancel"): ("cancel_job", "jobs"),
    ("get", "/datasets"): ("list_datasets", "datasets"),
    ("get", "/datasets/{dataset_id}"): ("get_dataset", "datasets"),
    ("get", "/datasets/{dataset_id}/files"): ("list_dataset_files", "datasets"),
    ("get", "/datasets/{dataset_id}/content/{path}"): ("get_dataset_file", "datasets"),
    ("get", "/datasets/{dataset_id}/episodes"): ("list_dataset_episodes", "datasets"),
    ("get", "/datasets/{dataset_id}/attempts"): ("list_dataset_attempts", "datasets"),
    ("post", "/datasets/import"): ("import_dataset", "datasets"),
    ("post", "/datasets/{dataset_id}/fit-skill-distribution"): ("fit_skill_distribution", "datasets"),
    ("post", "/policies"): ("create_policy", "policies"),
    ("get", "/policies"): ("list_policies", "policies"),
    ("get", "/policies/{policy_id}"): ("get_policy", "policies"),
    ("post", "/bc-runs"): ("create_bc_run", "bc-runs"),
    ("get", "/bc-runs"): ("list_bc_runs", "bc-runs"),
    ("get", "/bc-runs/{run_id}"): ("get_bc_run", "bc-runs"),
    ("post", "/bc-runs/{run_id}/cancel"): ("cancel_bc_run", "bc-runs"),
    ("post", "/evaluations"): ("create_evaluation", "evaluations"),
    ("get", "/evaluations"): ("list_evaluations", "evaluations"),
    ("get", "/evaluations/{evaluation_id}"): ("get_evaluation", "evaluations"),
    ("post", "/evaluations/{evaluation_id}/cancel"): ("cancel_evaluation", "evaluations"),
    ("get", "/evaluations/{evaluation_id}/strips/{object_index}"): ("get_evaluation_strip", "evaluations"),
    ("post", "/objects"): ("create_object", "objects"),
    ("post", "/objects/fit-distribution"): ("fit_object_distribution", "objects"),
    ("post", "/objects/import"): ("import_object", "objects"),
    ("get", "/objects"): ("list_objects", "objects"),
    ("get", "/objects/{object_id}"): ("get_object", "objects"),
    ("get", "/objects/{object_id}/pictures"): ("get_object_pictures", "objects"),
    ("delete", "/objects/{object_id}"): ("delete_object", "objects"),
    ("post", "/previews/shapes"): ("preview_shapes", "jobs"),
    ("get", "/healthz"): ("get_health", "health"),
    ("get", "/readyz"): ("get_readiness", "health"),
    ("get", "/metrics"): ("get_metrics", "health"),
}


def test_committed_document_is_the_apps() -> None:
    committed = DEFAULT_PATH.read_text()
    assert committed == render(openapi_document()), (
        "openapi/openapi.json is stale: run `make openapi` (python -m services.api.export_openapi) and commit it"
    )


def test_operation_ids_and_tags() -> None:
    document = json.loads(DEFAULT_PATH.read_text())
    found = {
        (method, path): (op["operationId"], *op["tags"])
        for path, ops in document["paths"].items()
        for method, op in ops.items()
    }
    assert found == EXPECTED_OPERATIONS


def test_resources_need_a_bearer_key_and_health_does_not() -> None:
    document = json.loads(DEFAULT_PATH.read_text())
    assert document["components"]["securitySchemes"]["HTTPBearer"] == {
        "type": "http",
        "scheme": "bearer",
        "description": "an API key; each key belongs to one tenant",
    }
    for path, ops in document["paths"].items():
        for op in ops.values():
            secured = "security" in op
            assert secured == (op["tags"] != ["health"]), path
            assert secured <= ("401" in op["responses"]), path
