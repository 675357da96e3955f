"""Every invalid value is a 422 that names the field and the allowed range."""

import json
from typing import Any

import pytest
from dexfactory.datasets.spec import MAX_TRAJECTORIES
from dexfactory.rl.policy_record import policy_record_key
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient

from tests.services.conftest import MAX_SHARDS, auth, job_body
from tests.services.conftest import MAX_TRAJECTORIES as SERVER_LIMIT


def errors_of(response: Any) -> list[dict[str, Any]]:
    assert response.status_code == 422, response.text
    detail: list[dict[str, Any]] = response.json()["detail"]
    return detail


def one_error(response: Any, *loc_part: str) -> dict[str, Any]:
    """The error whose location contains ``loc_part`` (in order)."""
    for error in errors_of(response):
        loc = [str(p) for p in error["loc"]]
        if all(part in loc for part in loc_part):
            return error
    raise AssertionError(f"no error at {loc_part} in {response.json()}")


def uniform(low: float, high: float) -> dict[str, Any]:
    return {"kind": "uniform", "low": low, "high": high}


def constant(value: float) -> dict[str, Any]:
    return {"kind": "constant", "value": value}


@pytest.mark.parametrize(
    ("field", "dist", "expected"),
    [
        ("eps1", constant(2.5), "(0, 2]"),
        ("eps2", uniform(0.0, 1.0), "(0, 2]"),
        ("eps1", {"kind": "normal", "mean": 1.0, "std": 0.5}, "(0, 2]"),  # unclipped normal leaves any range
        ("a1", constant(0.0), "(0.005, 1]"),
        ("a2", constant(0.003), "(0.005, 1]"),  # under the 5 mm floor on semi-axes
        ("a3", uniform(-0.02, 0.05), "(0.005, 1]"),
    ],
    ids=["eps1-constant", "eps2-uniform", "eps1-normal", "a1-zero", "a2-under-5mm", "a3-negative"],
)
def test_shape_outside_its_range(client: TestClient, field: str, dist: dict[str, Any], expected: str) -> None:
    response = client.post("/jobs", json=job_body(object_distribution={field: dist}), headers=auth())
    error = one_error(response, "body", "object_distribution")
    assert field in error["msg"] and expected in error["msg"]


def test_low_above_high(client: TestClient) -> None:
    response = client.post(
        "/jobs", json=job_body(skill_distribution={"elevation_deg": uniform(90, 70)}), headers=auth()
    )
    error = one_error(response, "elevation_deg", "uniform")
    assert "low (90.0) must be <= high (70.0)" in error["msg"]


def test_skill_outside_its_range(client: TestClient) -> None:
    response = client.post("/jobs", json=job_body(skill_distribution={"elevation_deg": constant(95)}), headers=auth())
    assert "elevation_deg" in one_error(response, "skill_distribution")["msg"]


def test_count_over_the_servers_limit(client: TestClient) -> None:
    response = client.post("/jobs", json=job_body(num_trajectories=SERVER_LIMIT + 1, shard_size=100), headers=auth())
    error = one_error(response, "num_trajectories")
    assert f"at most {SERVER_LIMIT}" in error["msg"]


def test_count_over_the_absolute_limit(client: TestClient) -> None:
    response = client.post("/jobs", json=job_body(num_trajectories=MAX_TRAJECTORIES + 1), headers=auth())
    error = one_error(response, "num_trajectories")
    assert error["type"] == "less_than_equal" and error["ctx"]["le"] == MAX_TRAJECTORIES


def test_count_below_one(client: TestClient) -> None:
    assert one_error(client.post("/jobs", json=job_body(num_trajectories=0), headers=auth()), "num_trajectories")


def test_too_many_shards(client: TestClient) -> None:
    response = client.post("/jobs", json=job_body(num_trajectories=MAX_SHARDS + 1, shard_size=1), headers=auth())
    error = one_error(response, "shard_size")
    assert f"at most {MAX_SHARDS}" in error["msg"] and "raise shard_size to at least 2" in error["msg"]


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"], ids=["nan", "inf", "minus-inf"])
def test_non_finite_numbers(client: TestClient, literal: str) -> None:
    # Python's json (what the API parses with) reads these literals; the spec must refuse them.
    placeholder = job_body(object_distribution={"a1": constant(0.03)})
    body = json.dumps(placeholder).replace("0.03", literal)
    response = client.post("/jobs", content=body, headers={**auth(), "Content-Type": "application/json"})
    error = one_error(response, "object_distribution", "a1")
    assert error["type"] == "finite_number"


def test_negative_std_and_bad_weights(client: TestClient) -> None:
    response = client.post(
        "/jobs",
        json=job_body(
            object_distribution={
                "a1": {"kind": "normal", "mean": 0.03, "std": -1, "clip_low": 0.02, "clip_high": 0.05}
            },
            skill_distribution={"azimuth_deg": {"kind": "choice", "values": [0, 90], "weights": [1]}},
        ),
        headers=auth(),
    )
    assert one_error(response, "a1", "normal", "std")["type"] == "greater_than_equal"
    assert "1 weights for 2 values" in one_error(response, "azimuth_deg", "choice")["msg"]


def test_unknown_policy(client: TestClient) -> None:
    error = one_error(client.post("/jobs", json=job_body(policy="no-such-policy"), headers=auth()), "policy")
    assert "no policy 'no-such-policy'" in error["msg"]


def test_unknown_field_and_odd_image(client: TestClient) -> None:
    response = client.post("/jobs", json=job_body(trajectories=5), headers=auth())
    assert one_error(response, "trajectories")["type"] == "extra_forbidden"
    response = client.post("/jobs", json=job_body(render={"width": 65, "height": 64}), headers=auth())
    assert "must be even" in errors_of(response)[0]["msg"]


def test_bad_query_and_path_values(client: TestClient) -> None:
    assert one_error(client.get("/jobs?limit=0", headers=auth()), "query", "limit")
    assert one_error(client.get("/jobs?state=exploded", headers=auth()), "query", "state")
    assert one_error(client.get("/jobs/not-a-job", headers=auth()), "path", "job_id")
    assert one_error(client.get("/datasets/Bad Id", headers=auth()), "path", "dataset_id")


def test_training_spec_is_validated(client: TestClient) -> None:
    response = client.post("/policies", json={"total_timesteps": 1, "ppo": {"learning_rate": 0}}, headers=auth())
    assert one_error(response, "total_timesteps")["type"] == "greater_than_equal"
    assert one_error(response, "ppo", "learning_rate")["type"] == "greater_than"
    # What the simulator would refuse once a worker took it is refused here, as for a job.
    slow = client.post("/policies", json={"timing": {"control_hz": 7.0}}, headers=auth())
    assert slow.status_code == 422 and "must divide the physics rate" in slow.text


def test_one_unreadable_policy_record_hides_only_itself(client: TestClient, s3_store: S3Store) -> None:
    small = {"total_timesteps": 64, "eval_every_timesteps": 64, "eval_shapes": 1, "validation_shapes": 0}
    kept, damaged = (client.post("/policies", json=small, headers=auth()).json()["policy_id"] for _ in range(2))
    record = s3_store.get_json(policy_record_key(damaged))
    s3_store.put_json(policy_record_key(damaged), {**record, "field_of_a_newer_trainer": 1})
    assert client.get(f"/policies/{damaged}", headers=auth()).status_code == 404
    assert client.get(f"/policies/{kept}", headers=auth()).status_code == 200
    assert [p["policy_id"] for p in client.get("/policies", headers=auth()).json()["items"]] == [kept]
    assert client.post("/policies", json=small, headers=auth()).status_code == 202  # its quota count reads them


# -- hostile and careless input: sizes, bounds, costs, the schema's own promises --------------------------


def test_a_body_over_the_limit_is_413_by_its_length_or_as_it_streams(settings: Any) -> None:
    from services.api.main import create_app

    with TestClient(create_app(settings.model_copy(update={"max_body_bytes": 4096}))) as small:
        padded = json.dumps({**job_body(), "task": "x" * 5000}).encode()
        response = small.post("/jobs", content=padded, headers={**auth(), "content-type": "application/json"})
        assert response.status_code == 413
        assert "4096 bytes (max_body_bytes)" in response.json()["detail"]

        def chunks() -> Any:  # no Content-Length: counted as it arrives
            yield b'{"task": "'
            for _ in range(10):
                yield b"x" * 1024
            yield b'"}'

        streamed = small.post("/jobs", content=chunks(), headers={**auth(), "content-type": "application/json"})
        assert streamed.status_code == 413
        assert small.post("/jobs", json=job_body(), headers=auth()).status_code == 202  # a normal body passes


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"skill_distribution": {"azimuth_deg": {"kind": "choice", "values": [0.0] * 1001}}}, "values"),
        ({"skill_distribution": {"azimuth_deg": {"kind": "choice", "values": [0.0], "weights": [-1.0]}}}, "weights"),
        ({"render": {"width": 64, "height": 64, "cameras": ["left"] * 5}}, "cameras"),
        ({"render": {"width": 64, "height": 64, "cameras": ["nope"]}}, "cameras"),
        ({"dataset": {"id": "grasps", "append": 0}}, "append"),
        ({"keep_rejected": "yes"}, "keep_rejected"),
    ],
)
def test_lists_are_bounded_and_bools_are_bools(client: TestClient, body: dict[str, Any], loc: str) -> None:
    response = client.post("/jobs", json={**job_body(), **body}, headers=auth())
    one_error(response, loc)


def test_net_arch_is_bounded_in_length_and_width(client: TestClient) -> None:
    for net_arch, loc in (([64] * 7, "net_arch"), ([10**6], "net_arch")):
        one_error(client.post("/policies", json={"ppo": {"net_arch": net_arch}}, headers=auth()), "ppo", loc)


def test_a_job_s_attempts_are_bounded_naming_the_limit(settings: Any) -> None:
    from services.api.main import create_app

    with TestClient(create_app(settings.model_copy(update={"max_attempts_per_job": 1000}))) as strict:
        body = job_body(num_trajectories=200, shard_size=10, max_attempts_per_trajectory=8)
        error = one_error(strict.post("/jobs", json=body, headers=auth()), "max_attempts_per_trajectory")
        assert "200 trajectories × 8 attempts each make 1600 attempts" in error["msg"]
        assert "max_attempts_per_job" in error["msg"]
        body["max_attempts_per_trajectory"] = 5
        assert strict.post("/jobs", json=body, headers=auth()).status_code == 202


@pytest.mark.parametrize(
    ("spec", "loc", "named"),
    [
        ({"total_timesteps": 2_000_000}, "total_timesteps", "max_training_timesteps"),
        ({"n_envs": 8}, "n_envs", "max_training_envs"),
        ({"total_timesteps": 100_000, "eval_every_timesteps": 1000, "eval_shapes": 50}, "eval_shapes",
         "max_training_eval_episodes"),
    ],
)  # fmt: skip
def test_a_training_s_cost_is_bounded_naming_the_limit(
    settings: Any, spec: dict[str, Any], loc: str, named: str
) -> None:
    from services.api.main import create_app

    limits = {"max_training_timesteps": 1_000_000, "max_training_envs": 4, "max_training_eval_episodes": 1000}
    with TestClient(create_app(settings.model_copy(update=limits))) as strict:
        error = one_error(strict.post("/policies", json=spec, headers=auth()), loc)
        assert named in error["msg"]


def test_a_distribution_s_kind_may_be_left_out_as_the_schema_says(client: TestClient) -> None:
    skill = {"elevation_deg": {"low": 70, "high": 80}, "standoff_m": {"value": 0.1}, "azimuth_deg": {"values": [0, 90]}}
    response = client.post("/jobs", json=job_body(skill_distribution=skill), headers=auth())
    assert response.status_code == 202, response.text
    kinds = {k: v["kind"] for k, v in response.json()["spec"]["skill_distribution"].items()}
    assert kinds == {"elevation_deg": "uniform", "standoff_m": "constant", "azimuth_deg": "choice"}
    for bad in ({}, {"value": 0.1, "low": 0.0}, {"kind": "triangular", "low": 0, "high": 1}):
        response = client.post("/jobs", json=job_body(skill_distribution={"standoff_m": bad}), headers=auth())
        assert response.status_code == 422, (bad, response.text)
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    for kind in ("Constant", "Uniform", "Normal", "Choice"):  # each kind's own fields, and no others
        assert schema[kind]["additionalProperties"] is False
        assert "kind" not in schema[kind].get("required", [])


def test_a_405_s_allow_lists_every_method_of_the_path(client: TestClient) -> None:
    for method, path, allowed in (
        ("OPTIONS", "/jobs", "GET, POST"),
        ("DELETE", "/policies", "GET, POST"),
        ("PUT", "/datasets/import", "POST"),
        ("DELETE", "/datasets/grasps", "GET"),
    ):
        response = client.request(method, path, headers=auth())
        assert response.status_code == 405 and response.headers["allow"] == allowed, (method, path)


def test_a_number_with_no_fraction_is_an_integer_as_the_schema_says(client: TestClient) -> None:
    body = json.dumps(job_body()).replace('"num_trajectories": 8', '"num_trajectories": 6.0')
    headers = {**auth(), "Content-Type": "application/json"}
    response = client.post("/jobs", content=body, headers=headers)
    assert response.status_code == 202, response.text
    assert response.json()["spec"]["num_trajectories"] == 6
    for bad in ('"num_trajectories": 6.5', '"num_trajectories": "6"'):  # a fraction, a string: still no integer
        response = client.post("/jobs", content=body.replace('"num_trajectories": 6.0', bad), headers=headers)
        one_error(response, "num_trajectories")
    schema = client.get("/openapi.json").json()["components"]["schemas"]["GenerationSpec"]["properties"]["seed"]
    assert float(schema["maximum"]) == schema["maximum"] == 2**53 - 1  # a bound a JSON double holds exactly


def test_an_evaluation_s_domain_error_speaks_of_the_kind_that_was_sent(client: TestClient) -> None:
    body = {
        "policy": {"kind": "bc", "id": "bc-000000000000-00000000"},
        "objects": [{"name": "box", "group": "ID", "rgb": [1, 0, 0], "shape": {"a1": 0.03, "a2": 0.03, "a3": 0.05,
                                                                             "eps1": 0.5, "eps2": 0.5}}],
    }  # fmt: skip
    named = errors_of(client.post("/evaluations", json={**body, "domain": "lab"}, headers=auth()))
    assert [e["loc"][1:] for e in named] == [["domain", "preset"]] and "'generation' or 'heldout'" in named[0]["msg"]
    custom = errors_of(client.post("/evaluations", json={**body, "domain": {"nope": 1}}, headers=auth()))
    assert custom and all(e["loc"][1:3] == ["domain", "custom"] for e in custom), custom


def test_an_integral_float_is_an_integer_and_a_fraction_is_refused(client: TestClient) -> None:
    """JSON Schema's reading (``dexfactory.schema_numbers``, which the CLI applies to spec files as well)."""
    body = '{"num_trajectories": 8.0, "shard_size": 4e0, "render": {"width": 64.0, "height": 64}, "seed": 1E1}'
    created = client.post("/jobs", content=body, headers={**auth(), "content-type": "application/json"})
    assert created.status_code == 202, created.text
    spec = created.json()["spec"]
    assert (spec["num_trajectories"], spec["shard_size"], spec["render"]["width"], spec["seed"]) == (8, 4, 64, 10)
    fraction = client.post("/jobs", json=job_body(num_trajectories=2.9, dataset={"id": "other"}), headers=auth())
    assert one_error(fraction, "num_trajectories")["msg"] == "Input should be a valid integer"


EVALUATION = {
    "policy": {"kind": "reference"},
    "objects": [{"name": "box", "group": "ID", "rgb": [1, 0, 0], "shape": {"a1": 0.03, "a2": 0.03, "a3": 0.05,
                                                                         "eps1": 0.5, "eps2": 0.5}}],
}  # fmt: skip


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("/evaluations", {**EVALUATION, "trials_per_object": "2"}, ("trials_per_object",)),
        ("/evaluations", {**EVALUATION, "seed": True}, ("seed",)),
        ("/evaluations", {**EVALUATION, "objects": [{**EVALUATION["objects"][0], "rgb": ["1", 0, 0]}]},  # type: ignore[index]
         ("objects", "rgb")),
        ("/bc-runs", {"datasets": [{"id": "sim", "weight": "1"}]}, ("datasets", "weight")),
        ("/bc-runs", {"datasets": [{"id": "sim"}], "inputs": {"image": 1}}, ("inputs", "image")),
    ],
)  # fmt: skip
def test_evaluation_and_bc_specs_refuse_a_value_of_the_wrong_json_type(
    client: TestClient, path: str, body: dict[str, Any], loc: tuple[str, ...]
) -> None:
    """Strict, as jobs and trainings are: "2" is not 2 and true is not 1."""
    one_error(client.post(path, json=body, headers=auth()), *loc)


def test_a_policy_still_training_is_refused_for_jobs_and_evaluations_alike(client: TestClient) -> None:
    small = {"total_timesteps": 64, "eval_every_timesteps": 64, "eval_shapes": 1, "validation_shapes": 0}
    policy_id = client.post("/policies", json=small, headers=auth()).json()["policy_id"]
    job = one_error(client.post("/jobs", json=job_body(policy=policy_id), headers=auth()), "policy")
    assert job["msg"].endswith(f"policy {policy_id!r} cannot generate this job: it is 'queued', not trained yet")
    body = {**EVALUATION, "policy": {"kind": "residual", "id": policy_id}}
    evaluation = one_error(client.post("/evaluations", json=body, headers=auth()), "policy")
    assert evaluation["msg"].endswith(f"policy {policy_id!r} cannot be evaluated here: it is 'queued', not trained yet")
