"""Links in the OpenAPI document: from each resource's create and list responses to every operation that takes
its id, so a client or a contract fuzzer's stateful phase can follow a created (``$response.body#/job_id``) or
listed (``$response.body#/items/0/job_id``) resource into GET by id, cancel, a dataset's files, and so on.

Only the resources are written here; the operations to link are found in the document by their path parameter,
so a route added under ``/jobs/{job_id}`` is linked without an edit here.
"""

from __future__ import annotations

from typing import Any

#: Each resource's id (the path parameter and the field of the resource's body: the same name), with the
#: operation that creates one (its 201 or 202 is the resource) and the one that lists them (a page of ``items``).
RESOURCES: dict[str, tuple[str, str]] = {
    "job_id": ("create_job", "list_jobs"),
    "dataset_id": ("import_dataset", "list_datasets"),
    "policy_id": ("create_policy", "list_policies"),
    "run_id": ("create_bc_run", "list_bc_runs"),
    "evaluation_id": ("create_evaluation", "list_evaluations"),
    "object_id": ("create_object", "list_objects"),
}

#: Path parameters besides the id, which no create or list response holds: a value every resource has.
CONSTANTS: dict[str, Any] = {
    "path": "manifest.json",  # GET /datasets/{dataset_id}/content/{path}: every dataset has its manifest
    "object_index": 0,  # GET /evaluations/{evaluation_id}/strips/{object_index}: an evaluation has 1 to 32 objects
}


def path_parameters(operation: dict[str, Any]) -> list[str]:
    return [p["name"] for p in operation.get("parameters", []) if p["in"] == "path"]


def add_links(document: dict[str, Any]) -> dict[str, Any]:
    """Add the links to ``document`` (FastAPI's) in place and return it."""
    operations = {
        op["operationId"]: (method, path, op) for path, ops in document["paths"].items() for method, op in ops.items()
    }
    for id_name, (create, listing) in RESOURCES.items():
        targets = {name: entry for name, entry in operations.items() if id_name in path_parameters(entry[2])}
        for source, pointer, which in ((create, id_name, "created"), (listing, f"items/0/{id_name}", "first listed")):
            [response] = [r for code, r in operations[source][2]["responses"].items() if code.startswith("2")]
            response["links"] = {}
            for target, (method, path, op) in targets.items():
                parameters = {name: CONSTANTS.get(name) for name in path_parameters(op)}
                parameters[id_name] = f"$response.body#/{pointer}"
                if None in parameters.values():
                    raise RuntimeError(f"{target} takes a path parameter that neither {source} nor CONSTANTS gives")
                constants = "".join(f"; {name} {value}" for name, value in parameters.items() if name != id_name)
                response["links"][target] = {
                    "operationId": target,
                    "parameters": parameters,
                    "description": f"{method.upper()} {path} with the {which} one's {id_name}{constants}",
                }
    return document
