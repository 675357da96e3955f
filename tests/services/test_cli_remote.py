"""The CLI over the SDK (``dexfactory jobs|datasets|policies|bc-runs|evaluations``) against the real stack (the
API and a sim worker as processes, Redis, S3), its errors and exit codes, and ``dexfactory demo --spec``."""

import hashlib
import json
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import typer
import yaml
from dexfactory.settings import Settings
from dexfactory.spec_files import read_spec_file
from dexfactory_cli import app
from dexfactory_cli.groups import results_text
from dexfactory_cli.remote import ExitCode
from dexfactory_sdk import models
from redis import Redis
from typer.testing import CliRunner, Result

from services.local_stack import ProcessGroup, api_command, settings_env, sim_env, wait_until_listening, worker_command
from tests.conftest import free_port
from tests.services.conftest import KEYS, MAX_TRAJECTORIES

STACK_REDIS = "redis://127.0.0.1:6379/11"  # its own: test_sdk's stack has 12, the service tests 13
EXAMPLE = Path(__file__).resolve().parents[2] / "docs/examples/job.yaml"
NO_SERVER = {"DEXFACTORY_API_URL": None, "DEXFACTORY_API_KEY": None, "DEXFACTORY_RETRIES": None}


def cli(*args: object, env: dict[str, str | None] | None = None) -> Result:
    return CliRunner().invoke(app, [str(a) for a in args], env={**NO_SERVER, **(env or {})})


def tiny_spec(folder: Path, dataset_id: str, **overrides: Any) -> Path:
    """The example spec, made small: 2 trajectories, 64x64."""
    spec = yaml.safe_load(EXAMPLE.read_text())
    spec.update(num_trajectories=2, shard_size=2, dataset={"id": dataset_id})
    spec["render"].update(width=64, height=64)
    spec.update(overrides)
    path = folder / f"{dataset_id}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.fixture
def stack(settings: Settings, tmp_path: Path) -> Iterator[dict[str, str | None]]:
    """The API and one sim worker as processes (no rl or bc worker: those runs stay queued); the CLI's
    environment for them. Everything started is stopped (and checked stopped)."""
    own = settings.model_copy(update={"redis_url": STACK_REDIS})
    Redis.from_url(STACK_REDIS).flushdb()
    group = ProcessGroup(tmp_path / "state")
    env = {**settings_env(own), **sim_env()}
    port = free_port()
    try:
        group.start("api", api_command(port), env)
        group.start("sim-worker-0", worker_command("sim"), env)
        wait_until_listening(port)
        yield {"DEXFACTORY_API_URL": f"http://127.0.0.1:{port}", "DEXFACTORY_API_KEY": KEYS["alpha"]}
    finally:
        group.stop()
        Redis.from_url(STACK_REDIS).flushdb()
        assert group.running() == []


@pytest.mark.slow
def test_submit_wait_list_get_and_download_against_the_real_stack(stack: dict[str, str | None], tmp_path: Path) -> None:
    spec = tiny_spec(tmp_path, "cli-grasps")
    submitted = cli("jobs", "submit", spec, "--wait", "--json", env=stack)
    assert submitted.exit_code == 0, submitted.output
    job = json.loads(submitted.stdout)  # one JSON document, nothing else on stdout
    assert job["state"] == "succeeded" and job["result"]["accepted"] == 2 and job["dataset_id"] == "cli-grasps"
    assert job["spec"]["seed"] == 7 and job["spec"]["randomization"]["standing_prob"] == 0.2  # the file's fields
    assert f"job {job['job_id']}" in submitted.stderr and "succeeded: 2/2 accepted" in submitted.stderr  # the bar
    job_id = job["job_id"]

    listed = cli("jobs", "ls", "--json", env=stack)
    assert listed.exit_code == 0 and [j["job_id"] for j in json.loads(listed.stdout)] == [job_id]
    table = cli("jobs", "ls", "--state", "succeeded", env=stack)
    assert table.exit_code == 0 and job_id in table.stdout and "cli-grasps" in table.stdout
    got = cli("jobs", "get", job_id, "--json", env=stack)
    assert json.loads(got.stdout)["progress"] == job["progress"]
    human = cli("jobs", "get", job_id, env=stack)
    assert "succeeded" in human.stdout and "2/2" in human.stdout and "cli-grasps" in human.stdout

    datasets = json.loads(cli("datasets", "ls", "--json", env=stack).stdout)
    assert [(d["dataset_id"], d["episodes"]) for d in datasets] == [("cli-grasps", 2)]
    manifest = json.loads(cli("datasets", "get", "cli-grasps", "--json", env=stack).stdout)
    assert manifest["info"]["total_episodes"] == 2
    assert "episodes" in cli("datasets", "get", "cli-grasps", env=stack).stdout

    folder = tmp_path / "downloaded"
    downloaded = cli("datasets", "download", "cli-grasps", folder, "--json", env=stack)
    assert downloaded.exit_code == 0, downloaded.output
    report = json.loads(downloaded.stdout)
    assert report["path"] == str(folder) and set(report["downloaded"]) == {*manifest["files"], "manifest.json"}
    for path, info in manifest["files"].items():
        assert hashlib.sha256((folder / path).read_bytes()).hexdigest() == info["sha256"]
    assert (folder / "manifest.json").is_file()
    from dexfactory.datasets import open as open_dataset

    ds = open_dataset(folder)
    assert ds.num_episodes == 2 and ds.episode_frames(0, "left").shape[1:] == (64, 64, 3)
    again = cli("datasets", "download", "cli-grasps", folder, "--no-progress", env=stack)
    assert again.exit_code == 0 and f"{len(manifest['files'])} already complete" in again.stdout  # manifest.json anew

    # The server's own answers, as exit codes and one line each.
    ended = cli("jobs", "cancel", job_id, env=stack)
    assert ended.exit_code == ExitCode.CONFLICT and "already" in ended.stderr and ended.stdout == ""
    missing = cli("jobs", "get", "job-000000000000-00000000", "--json", env=stack)
    assert missing.exit_code == ExitCode.NOT_FOUND and missing.stdout == ""
    assert missing.stderr.startswith("error: not found (404)")
    too_many = cli("jobs", "submit", tiny_spec(tmp_path, "big", num_trajectories=MAX_TRAJECTORIES + 1), env=stack)
    assert too_many.exit_code == ExitCode.INVALID  # valid locally, over this server's limit
    assert "num_trajectories" in too_many.stderr and str(MAX_TRAJECTORIES) in too_many.stderr
    wrong = cli("jobs", "ls", env={**stack, "DEXFACTORY_API_KEY": "not-the-key-123"})
    assert wrong.exit_code == ExitCode.AUTH and "refused the key" in wrong.stderr
    assert "not-the-key-123" not in wrong.output


@pytest.mark.slow
def test_policies_bc_runs_and_evaluations_round_trip(stack: dict[str, str | None], tmp_path: Path) -> None:
    """No rl or bc worker runs here: what is submitted stays queued, which is what ls/get/cancel need."""
    policy_spec = tmp_path / "policy.json"
    policy_spec.write_text(json.dumps({"total_timesteps": 1024, "n_envs": 1}))
    trained = cli("policies", "train", policy_spec, "--json", env=stack)
    assert trained.exit_code == 0, trained.output
    policy = json.loads(trained.stdout)
    assert policy["status"] == "queued" and policy["spec"]["total_timesteps"] == 1024
    assert [p["policy_id"] for p in json.loads(cli("policies", "ls", "--json", env=stack).stdout)] == [
        policy["policy_id"]
    ]
    assert "0/1024" in cli("policies", "get", policy["policy_id"], env=stack).stdout

    # A BC run needs a dataset of the tenant's: the 422 names the field.
    bc_spec = tmp_path / "bc.yaml"
    bc_spec.write_text("datasets:\n  - {id: nowhere, weight: 1}\noptimisation: {epochs: 1}\n")
    refused = cli("bc-runs", "submit", bc_spec, env=stack)
    assert refused.exit_code == ExitCode.INVALID and "datasets.0.id" in refused.stderr

    evaluation_spec = tmp_path / "evaluation.yaml"
    evaluation_spec.write_text(
        yaml.safe_dump(
            {
                "policy": {"kind": "reference"},
                "trials_per_object": 1,
                "objects": [
                    {
                        "name": "box",
                        "group": "ID",
                        "rgb": [1.0, 0.5, 0.05],
                        "shape": {"a1": 0.04, "a2": 0.02, "a3": 0.05, "eps1": 0.1, "eps2": 0.1},
                    }
                ],
            }
        )
    )
    submitted = cli("evaluations", "submit", evaluation_spec, "--json", env=stack)
    assert submitted.exit_code == 0, submitted.output
    evaluation_id = json.loads(submitted.stdout)["evaluation_id"]
    listed = cli("evaluations", "ls", env=stack)
    assert evaluation_id in listed.stdout and "reference" in listed.stdout
    cancelled = cli("evaluations", "cancel", evaluation_id, "--json", env=stack)
    assert cancelled.exit_code == 0 and json.loads(cancelled.stdout)["status"] == "cancelled"
    assert "cancelled" in cli("evaluations", "get", evaluation_id, env=stack).stdout
    again = cli("evaluations", "cancel", evaluation_id, env=stack)
    assert again.exit_code == ExitCode.CONFLICT
    assert cli("bc-runs", "ls", "--json", env=stack).stdout.strip() == "[]"


def test_a_bad_spec_names_the_field_and_sends_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "num_trajectories: 0\nrender: {width: 64, height: 64}\nobject_distribution:\n"
        "  eps1: {kind: constant, value: 3}\nshard_sise: 4\n"
    )
    # No server anywhere: the spec is refused before the URL is even looked at.
    result = cli("jobs", "submit", bad)
    assert result.exit_code == ExitCode.INVALID and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1
    assert "num_trajectories: Input should be greater than or equal to 1 (allowed: ≥ 1)" in result.stderr
    assert "object_distribution.superquadric: eps1" in result.stderr and "(0, 2]" in result.stderr
    assert "shard_sise: Extra inputs are not permitted" in result.stderr
    odd = tmp_path / "odd.json"
    odd.write_text(json.dumps({"render": {"width": 63, "height": 64}}))
    result = cli("jobs", "submit", odd)
    assert result.exit_code == ExitCode.INVALID and "spec: render width and height must be even" in result.stderr
    broken = tmp_path / "broken.yaml"
    broken.write_text("render: [64\n")
    assert cli("jobs", "submit", broken).exit_code == ExitCode.INVALID
    assert cli("jobs", "submit", tmp_path / "absent.yaml").exit_code == ExitCode.USAGE
    bc = tmp_path / "bc.yaml"
    bc.write_text("datasets: []\n")
    result = cli("bc-runs", "submit", bc)
    assert result.exit_code == ExitCode.INVALID and "datasets:" in result.stderr


def test_a_spec_file_reads_integral_floats_as_the_api_does(tmp_path: Path) -> None:
    """The API takes 16.0 for an integer (JSON Schema's reading); the local check must not refuse what it takes."""
    spec = {"num_trajectories": 16.0, "shard_size": 4.0, "render": {"width": 64.0, "height": 6.4e1}}
    as_json = tmp_path / "floats.json"
    as_json.write_text(json.dumps(spec))
    as_yaml = tmp_path / "floats.yaml"
    as_yaml.write_text("num_trajectories: 16.0\nshard_size: 4.0\nrender: {width: 64.0, height: 6.4e+1}\n")
    for path in (as_json, as_yaml):
        data = read_spec_file(path)
        assert data == {"num_trajectories": 16, "shard_size": 4, "render": {"width": 64, "height": 64}}
        assert all(type(v) is int for v in (data["num_trajectories"], data["shard_size"], *data["render"].values()))
        result = cli("jobs", "submit", path)  # valid locally: what stops it is that no server is configured
        assert result.exit_code == ExitCode.CONFIG, result.output
    fraction = tmp_path / "fraction.yaml"
    fraction.write_text("num_trajectories: 2.5\n")  # a real fraction is still refused, naming the field
    result = cli("jobs", "submit", fraction)
    assert result.exit_code == ExitCode.INVALID and "num_trajectories:" in result.stderr
    result = cli("demo", "--spec", fraction)
    assert result.exit_code == ExitCode.INVALID and "num_trajectories:" in result.stderr


def test_a_spec_file_that_is_not_utf8_or_not_readable_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name in ("bom.json", "bom.yaml"):
        (tmp_path / name).write_bytes(b"\xff\xfe{}")
    for args in (("policies", "train", "bom.json"), ("jobs", "submit", "bom.yaml"), ("demo", "--spec", "bom.json")):
        result = cli(*args[:-1], tmp_path / args[-1])
        assert result.exit_code == ExitCode.INVALID, (args, result.output)
        assert (
            result.stderr
            == f"error: {tmp_path / args[-1]}: not UTF-8 text (invalid start byte at byte 0); save it as UTF-8\n"
        )
    with_bom = tmp_path / "with-bom.json"
    with_bom.write_bytes(b"\xef\xbb\xbf" + json.dumps({"total_timesteps": 1024}).encode())  # a UTF-8 BOM is fine
    assert read_spec_file(with_bom) == {"total_timesteps": 1024}
    with pytest.raises(typer.Exit) as failed:
        read_spec_file(tmp_path)  # a folder: an OSError, not a traceback
    assert failed.value.exit_code == ExitCode.INVALID
    assert capsys.readouterr().err.startswith(f"error: {tmp_path}: cannot be read: ")


def test_a_missing_url_or_key_or_an_unreachable_server_says_how_to_set_it(tmp_path: Path) -> None:
    result = cli("jobs", "ls")
    assert result.exit_code == ExitCode.CONFIG and "no API URL" in result.stderr
    assert "DEXFACTORY_API_URL" in result.stderr and "--api-url" in result.stderr
    result = cli("datasets", "ls", "--json", env={"DEXFACTORY_API_URL": "http://127.0.0.1:8000"})
    assert result.exit_code == ExitCode.CONFIG and result.stdout == ""
    assert "no API key" in result.stderr and "DEXFACTORY_API_KEY" in result.stderr
    url = f"http://127.0.0.1:{free_port()}"
    result = cli("jobs", "get", "job-x", "--api-url", url, "--api-key", "sekrit-key-42", "--retries", "1")
    assert result.exit_code == ExitCode.CONNECTION
    assert f"cannot reach the dexfactory API at {url}" in result.stderr and "DEXFACTORY_API_URL" in result.stderr
    assert "sekrit-key-42" not in result.output
    shown = cli("jobs", "submit", "--help", env={"DEXFACTORY_API_KEY": "sekrit-key-42"})
    assert shown.exit_code == 0 and "sekrit-key-42" not in shown.output and "--wait" in shown.output


def test_each_group_has_the_commands_its_row_of_the_table_has() -> None:
    """The groups are built from the SDK's resource table: a cancel where the row cancels, --wait where it runs."""
    groups = typer.main.get_command(app).commands  # type: ignore[attr-defined]
    assert {
        name: set(groups[name].commands) for name in ("jobs", "datasets", "policies", "bc-runs", "evaluations")
    } == {
        "jobs": {"submit", "ls", "get", "cancel"},
        "datasets": {"ls", "get", "download"},
        "policies": {"train", "ls", "get"},
        "bc-runs": {"submit", "ls", "get", "cancel"},
        "evaluations": {"submit", "ls", "get", "cancel"},
    }
    assert {"demo", "pictures", "evaluate", "store-init"} <= set(groups)  # the local commands, beside them
    waits = {name for name in groups if name in {"jobs", "datasets", "policies"}
             if any(p.name == "wait" for p in groups[name].commands["get"].params)}  # fmt: skip
    assert waits == {"jobs", "policies"}


def test_an_id_no_url_path_can_carry_is_refused_before_anything_is_sent() -> None:
    """``teleop/episodes`` would reach the episodes route, ``teleop/../teleop2`` another dataset and ``""`` the
    list's redirect: each is one line and exit code 8, with no server at the URL (nothing is sent)."""
    server = {
        "DEXFACTORY_API_URL": f"http://127.0.0.1:{free_port()}",
        "DEXFACTORY_API_KEY": "k",
        "DEXFACTORY_RETRIES": "1",
    }
    for args in (
        ("datasets", "get", "teleop/episodes"),
        ("datasets", "download", "teleop/../teleop2"),
        ("jobs", "get", ""),
        ("jobs", "cancel", ".."),
        ("policies", "get", "x/y"),
        ("bc-runs", "cancel", ""),
        ("evaluations", "get", "."),
    ):
        result = cli(*args, env=server)
        assert result.exit_code == ExitCode.INVALID, (args, result.output)
        assert result.stderr.startswith("error: invalid argument: ") and " id" in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and result.stdout == ""


def test_evaluations_print_the_table_form_as_evaluate_does() -> None:
    from dexfactory.bc.evaluation_record import EvaluationResults

    data = {
        "domain": {},
        "groups": {
            "ID": {"successes": 3, "trials": 4, "table": "3/4 (75%)"},
            "OOD": {"successes": 0, "trials": 2, "table": "0/2 (0%)"},
        },
        "objects": [
            {"name": "orange_box", "group": "ID", "successes": 3, "trials": 4, "table": "3/4 (75%)"},
            {"name": "mug", "group": "OOD", "successes": 0, "trials": 2, "table": "0/2 (0%)"},
        ],
    }
    assert results_text(models.EvaluationResults.model_validate(data)) == EvaluationResults.model_validate(data).text()
    from dexfactory_cli.groups import evaluation_text

    evaluation = models.Evaluation.model_validate(
        {
            "created_at": datetime(2026, 1, 1, tzinfo=UTC),
            "evaluation_id": "ev-1",
            "progress": {"trials_done": 6, "trials_total": 6},
            "spec": {
                "policy": {"kind": "reference"},
                "objects": [
                    {
                        "name": "mug",
                        "group": "OOD",
                        "rgb": [1, 1, 1],
                        "shape": {"a1": 0.04, "a2": 0.02, "a3": 0.05, "eps1": 0.1, "eps2": 0.1},
                    }
                ],
            },
            "status": "succeeded",
            "results": data,
        }
    )
    text = evaluation_text(evaluation)
    assert "succeeded" in text and text.endswith(EvaluationResults.model_validate(data).text())


@pytest.mark.slow
def test_demo_runs_a_spec_file_locally(tmp_path: Path) -> None:
    """The example spec, with demo's options given on the command line overriding its fields."""
    result = cli("demo", "--spec", EXAMPLE, "--count", 2, "--shard-size", 2, "--size", 64, "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert "overridden by --count, --size, --shard-size" in result.stdout
    root = tmp_path / "datasets" / "example-grasps"  # the file's dataset id
    assert f"dataset  {root}" in result.stdout
    manifest = json.loads((root / "manifest.json").read_text())
    (job,) = manifest["jobs"]
    spec = job["spec"]
    assert (spec["num_trajectories"], spec["shard_size"], spec["render"]["width"]) == (2, 2, 64)  # the options
    assert (spec["seed"], spec["policy"], spec["randomization"]["standing_prob"]) == (7, "reference", 0.2)  # the file
    assert manifest["counts"]["accepted"] == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("scene: {hand: three_fingers}\n")
    result = cli("demo", "--spec", bad)
    assert result.exit_code == ExitCode.INVALID and "scene.hand" in result.stderr
    # Another job into the same dataset, refused before anything is generated, in the options' words.
    again = cli(
        "demo", "--spec", EXAMPLE, "--count", 2, "--shard-size", 2, "--size", 64, "--seed", 8, "--out", tmp_path
    )
    assert again.exit_code == 2 and "generated" not in again.stdout
    assert again.stderr.splitlines()[-1] == (  # after the progress bar's first draw
        f"error: dataset 'example-grasps' already exists in {tmp_path}; pass --append (or set dataset.append: true "
        f"in {EXAMPLE}) to add to it, or choose another --dataset"
    )
    appended = cli("demo", "--spec", EXAMPLE, "--count", 1, "--size", 64, "--seed", 8, "--append", "--out", tmp_path)
    assert appended.exit_code == 0, appended.output
    assert appended.stderr.replace("\r", "\n").strip().splitlines()[-1].startswith("accepted: 100%|")  # 1 of 1
    assert json.loads((root / "manifest.json").read_text())["counts"]["accepted"] == 3


def test_demo_names_the_option_that_gave_an_invalid_value(tmp_path: Path) -> None:
    """Not pydantic's dump of the spec: the option, the rule, and nothing generated."""
    for args, expected in (
        (("--size", 33), "--size: render width and height must be even (H.264 video)"),
        (("--dataset", "Bad_Id"), "--dataset: String should match pattern"),
        (("--count", 4, "--shard-size", 2, "--hand", "shadow_lite", "--size", 33), "--size: render width"),
    ):
        result = cli("demo", *args, "--out", tmp_path)
        assert result.exit_code == ExitCode.USAGE, result.output
        assert result.stderr.startswith("error: ") and len(result.stderr.splitlines()) == 1
        assert expected in result.stderr and "validation error" not in result.stderr
    spec = tmp_path / "spec.yaml"
    spec.write_text("render: {width: 31, height: 31}\nnum_trajectories: 2\n")
    from_file = cli("demo", "--spec", spec, "--out", tmp_path)  # the file's value: named by its field
    assert from_file.exit_code == ExitCode.INVALID and "GenerationSpec: spec: render width" in from_file.stderr
    spec.write_text("num_trajectories: 2\n")
    overridden = cli("demo", "--spec", spec, "--dataset", "Bad_Id", "--out", tmp_path)  # named by the option
    assert overridden.exit_code == ExitCode.INVALID, overridden.output
    assert "GenerationSpec: --dataset: String should match pattern" in overridden.stderr
    assert not (tmp_path / "datasets").exists()


def test_evaluate_reads_a_yaml_spec_as_evaluations_submit_does(tmp_path: Path) -> None:
    spec = tmp_path / "evaluation.yaml"
    spec.write_text(
        "policy: {kind: reference}\ntrials_per_object: 0\nobjects:\n"
        "  - {name: box, group: ID, rgb: [1, 0.5, 0], shape: {a1: 0.03, a2: 0.03, a3: 0.05, eps1: 0.3, eps2: 0.3}}\n"
    )
    result = cli("evaluate", spec, "--store", tmp_path / "store")
    assert result.exit_code == ExitCode.INVALID, result.output
    assert f"{spec} is not a valid EvaluationSpec: trials_per_object: Input should be greater" in result.stderr
    assert cli("evaluate", tmp_path / "absent.yaml").exit_code == ExitCode.USAGE
