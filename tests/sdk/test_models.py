"""The SDK's models are the API's contract: generated from ``openapi/openapi.json`` and checked against it,
and importing the SDK pulls in nothing heavy."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from dexfactory_sdk import models
from pydantic import BaseModel

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS = json.loads((ROOT / "openapi/openapi.json").read_text())["components"]["schemas"]


def test_the_generated_models_are_current() -> None:
    """``python sdk/tools/generate_models.py`` writes what is committed (rerun it after ``make openapi``)."""
    done = subprocess.run(
        [sys.executable, "sdk/tools/generate_models.py", "--check"], cwd=ROOT, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    "name", sorted(n for n, s in SCHEMAS.items() if s.get("type") == "object" and not n.startswith("Body_"))
)  # a Body_ schema is a multipart form: the client sends its fields, it has no model
def test_every_model_has_the_schema_fields_and_required_ones(name: str) -> None:
    model = getattr(models, name)
    assert isinstance(model, type) and issubclass(model, BaseModel)
    schema = SCHEMAS[name]
    wire = {field.alias or attribute: field for attribute, field in model.model_fields.items()}
    assert set(wire) == set(schema.get("properties", {}))
    assert {n for n, f in wire.items() if f.is_required()} == set(schema.get("required", []))


def test_enums_are_literals_of_the_schema_values() -> None:
    assert models.RunStatus.__args__ == tuple(SCHEMAS["RunStatus"]["enum"])  # type: ignore[attr-defined]


def test_bounds_come_from_the_schema() -> None:
    with pytest.raises(ValueError, match="less than or equal to 100000"):
        models.GenerationSpec(num_trajectories=100_001)
    at = "2030-01-01T00:00:00Z"
    summary = models.DatasetSummary.model_validate(
        {"dataset_id": "d", "episodes": 1, "frames": 2, "yield": 0.5, "jobs": [], "created_at": at, "updated_at": at}
    )
    assert summary.yield_ == 0.5 and summary.model_dump(mode="json")["yield"] == 0.5


def test_importing_the_sdk_pulls_in_no_simulator_learner_or_factory() -> None:
    code = (
        "import sys, dexfactory_sdk, dexfactory_sdk.models, dexfactory_sdk.aio; "
        "print(sorted({m.split('.')[0] for m in sys.modules}))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    loaded = set(json.loads(done.stdout.replace("'", '"')))
    assert not loaded & {"dexfactory", "services", "mujoco", "torch", "numpy", "gymnasium", "stable_baselines3"}
    assert {"httpx", "pydantic"} <= loaded


#: Operations of the contract the SDK answers under another name, or leaves to the browser console.
RENAMED = {
    "list_dataset_files": "dataset_files", "get_health": "health", "get_readiness": "readiness",
    "create_object": "upload_object", "get_object_pictures": "object_pictures",
}  # fmt: skip
CONSOLE_ONLY = {
    "get_metrics", "preview_shapes", "get_dataset_file", "list_dataset_attempts", "list_dataset_episodes",
    "get_evaluation_strip",
}  # fmt: skip


def test_every_operation_of_the_contract_has_a_method_in_both_clients() -> None:
    from dexfactory_sdk import AsyncClient, Client

    document = json.loads((ROOT / "openapi/openapi.json").read_text())
    operations = {op["operationId"] for path in document["paths"].values() for op in path.values()}
    wanted = {RENAMED.get(o, o) for o in operations - CONSOLE_ONLY}
    assert not {o for o in wanted if not hasattr(Client, o)}
    assert not {o for o in wanted if not hasattr(AsyncClient, o)}
