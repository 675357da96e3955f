"""compose.yaml parses and has the `make up` topology, deployed safely: no default secrets, ports on loopback
unless opted in, healthchecks, a non-root image with the robot models baked in, pinned images, the bucket made
once. Structure only: `make compose-smoke` (deploy/compose_smoke.sh) runs the stack for real."""

import json
import os
import re
import subprocess
from dataclasses import replace
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "compose.yaml"
SMOKE = ROOT / "deploy" / "compose.smoke.yaml"
DOCKERFILE = ROOT / "deploy" / "Dockerfile"
FACTORY = ("api", "sim-worker", "rl-worker", "bc-worker")
SECRETS = (
    "DEXFACTORY_API_KEYS",
    "DEXFACTORY_S3_ACCESS_KEY",
    "DEXFACTORY_S3_SECRET_KEY",
    "DEXFACTORY_S3_PRESIGN_ACCESS_KEY",
    "DEXFACTORY_S3_PRESIGN_SECRET_KEY",
)


def _services() -> dict:
    return yaml.safe_load(COMPOSE.read_text())["services"]


def test_compose_topology() -> None:
    services = _services()
    assert set(services) == {"redis", "minio", "store-init", *FACTORY}
    assert services["sim-worker"]["deploy"]["replicas"] >= 1 and "container_name" not in services["sim-worker"]
    assert services["api"]["command"][:3] == ["uvicorn", "--factory", "services.api.main:create_app"]
    assert services["sim-worker"]["command"] == ["python", "-m", "services.sim_worker", "--queue", "sim"]
    assert services["rl-worker"]["command"] == ["python", "-m", "services.rl_trainer"]
    assert services["bc-worker"]["command"] == ["python", "-m", "services.bc_trainer"]
    for name in (*FACTORY, "store-init"):
        service = services[name]
        assert service["build"] == {"context": ".", "dockerfile": "deploy/Dockerfile"}
        env = service["environment"]
        assert env["DEXFACTORY_REDIS_URL"].startswith("redis://redis:")
        assert env["DEXFACTORY_S3_ENDPOINT"] == "minio:9000"
    assert (ROOT / "deploy" / "Dockerfile").is_file()


def test_no_default_secrets() -> None:
    """Every secret is a required variable (`${VAR:?message}`): compose refuses to start without it."""
    text = COMPOSE.read_text()
    for var in SECRETS:
        uses = re.findall(r"\$\{" + var + r"([^}]*)\}", text)
        assert uses and all(use.startswith(":?") for use in uses), (var, uses)
    assert "minioadmin" not in text and "change-me" not in text
    services = _services()
    for name in FACTORY:
        env = services[name]["environment"]
        assert env["DEXFACTORY_API_KEYS"].startswith("${DEXFACTORY_API_KEYS:?")
    minio_env = services["minio"]["environment"]
    assert minio_env["MINIO_ROOT_USER"].startswith("${DEXFACTORY_S3_ACCESS_KEY:?")
    assert minio_env["MINIO_ROOT_PASSWORD"].startswith("${DEXFACTORY_S3_SECRET_KEY:?")


def test_ports_on_loopback_unless_opted_in() -> None:
    published = [port for service in _services().values() for port in service.get("ports", [])]
    assert published, "the API and S3 are published"
    for port in published:
        assert isinstance(port, str) and port.startswith("${DEXFACTORY_BIND:-127.0.0.1}:"), port
        assert len(port.split(":")) >= 3, port  # host address, host port, container port


def test_healthchecks_and_startup_order() -> None:
    services = _services()
    one_shot = {"store-init"}
    for name, service in services.items():
        if name in one_shot:
            assert "healthcheck" not in service and service.get("restart", "no") == "no"
            continue
        test = service["healthcheck"]["test"]
        assert test[0] == "CMD" and len(test) > 1, name
    for name in ("sim-worker", "rl-worker", "bc-worker"):
        check = " ".join(services[name]["healthcheck"]["test"])
        assert "rq:workers" in check and "gethostname" in check  # its RQ worker is registered in Redis
    for name in FACTORY:
        depends = services[name]["depends_on"]
        assert depends["redis"] == {"condition": "service_healthy"}
        assert depends["minio"] == {"condition": "service_healthy"}
        # The bucket is made once, by store-init, before any worker starts: N workers never race to make it.
        assert depends["store-init"] == {"condition": "service_completed_successfully"}
    assert services["store-init"]["depends_on"]["minio"] == {"condition": "service_healthy"}
    # It also makes the read-only key presigned URLs are signed with (dexfactory.storage.presign_access).
    assert services["store-init"]["command"] == ["dexfactory", "store-init"]


def test_pinned_images_and_no_mounts_of_the_models() -> None:
    services = _services()
    for name, service in services.items():
        image = service["image"]
        if name in ("redis", "minio"):
            assert ":" in image and not image.endswith(":latest") and "$" not in image, image
        else:
            assert image.startswith("${DEXFACTORY_IMAGE:-dexfactory:") and "latest" not in image, image
        for volume in service.get("volumes", []):
            assert "menagerie" not in str(volume), (name, volume)
    assert "latest" not in COMPOSE.read_text()


def test_dockerfile_bakes_models_and_drops_root() -> None:
    text = DOCKERFILE.read_text()
    base = re.search(r"^ARG BASE_IMAGE=(\S+)$", text, re.M)
    assert base and ":" in base.group(1) and not base.group(1).endswith(":latest")
    assert re.search(r"^ENV .*MENAGERIE_ROOT=/opt/menagerie\b", text, re.M) and "/opt/menagerie/shadow_hand" in text
    assert "mujoco_menagerie" in text  # the loader: baked from a local copy or downloaded at build time
    users = re.findall(r"^USER (\S+)$", text, re.M)
    assert users and users[-1].split(":")[0] not in ("root", "0"), "the containers run as a non-root user"


def test_smoke_override_swaps_only_the_stand_ins() -> None:
    smoke = yaml.safe_load(SMOKE.read_text())["services"]
    assert set(smoke) == {"redis", "minio", "store-init"}
    assert smoke["minio"]["command"][0] == "moto_server"
    assert "healthcheck" in smoke["minio"]
    # moto has no MinIO admin API: the smoke's store-init makes the bucket and leaves the presign key as it is.
    assert smoke["store-init"] == {"command": ["dexfactory", "store-init", "--no-presign-user"]}


def test_gen_env_writes_every_secret_fresh(tmp_path: Path) -> None:
    out = tmp_path / "compose.env"
    key = subprocess.run(
        ["bash", str(ROOT / "deploy" / "gen-env.sh"), str(out)], check=True, capture_output=True, text=True
    ).stdout.strip()
    values = dict(line.split("=", 1) for line in out.read_text().splitlines() if line and not line.startswith("#"))
    assert set(values) == set(SECRETS)
    assert key in values["DEXFACTORY_API_KEYS"]
    assert len(set(values.values())) == len(SECRETS)  # the presign key is not the store's
    assert out.stat().st_mode & 0o077 == 0


def test_gen_env_writes_the_same_keys_as_seaweedfs_identities(tmp_path: Path) -> None:
    from services.seaweedfs import presign_identity, services_identity

    env = {**os.environ, "DEXFACTORY_STORE_URI": "s3://grasps/team/a/"}
    subprocess.run(["bash", str(ROOT / "deploy" / "gen-env.sh"), str(tmp_path / "c.env")], env=env, check=True)
    values = dict(line.split("=", 1) for line in (tmp_path / "c.env").read_text().splitlines() if "=" in line)
    written = tmp_path / "c.s3-identities.json"
    assert written.stat().st_mode & 0o077 == 0
    services, presign = json.loads(written.read_text())["identities"]
    expected = (services_identity("grasps"), values["DEXFACTORY_S3_ACCESS_KEY"], values["DEXFACTORY_S3_SECRET_KEY"])
    expected_presign = (presign_identity("grasps", "team/a"), values["DEXFACTORY_S3_PRESIGN_ACCESS_KEY"],
                        values["DEXFACTORY_S3_PRESIGN_SECRET_KEY"])  # fmt: skip
    for identity, (made, access, secret) in ((services, expected), (presign, expected_presign)):
        assert identity == replace(made, access_key=access, secret_key=secret).to_json()
    assert presign["actions"] == ["Read:grasps/team/a/datasets/*"]
    again = subprocess.run(["bash", str(ROOT / "deploy" / "gen-env.sh"), str(tmp_path / "c.env")], capture_output=True)
    assert again.returncode == 1  # never overwritten
