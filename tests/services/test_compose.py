"""deploy/docker-compose.yml parses and has the `make up` topology (docker cannot run here)."""

from pathlib import Path

import yaml

COMPOSE = Path(__file__).resolve().parents[2] / "deploy" / "docker-compose.yml"


def test_compose_topology() -> None:
    compose = yaml.safe_load(COMPOSE.read_text())
    services = compose["services"]
    assert set(services) == {"redis", "minio", "api", "sim-worker", "rl-worker", "bc-worker"}
    assert services["sim-worker"]["deploy"]["replicas"] >= 1 and "container_name" not in services["sim-worker"]
    assert services["api"]["command"][:3] == ["uvicorn", "--factory", "services.api.main:create_app"]
    assert services["sim-worker"]["command"] == ["python", "-m", "services.sim_worker", "--queue", "sim"]
    assert services["rl-worker"]["command"] == ["python", "-m", "services.rl_trainer"]
    assert services["bc-worker"]["command"] == ["python", "-m", "services.bc_trainer"]
    for name in ("api", "sim-worker", "rl-worker", "bc-worker"):
        env = services[name]["environment"]
        assert env["DEXFACTORY_REDIS_URL"].startswith("redis://redis:")
        assert env["DEXFACTORY_S3_ENDPOINT"] == "minio:9000"
        assert set(services[name]["depends_on"]) == {"redis", "minio"}
    assert (COMPOSE.parent / "Dockerfile").is_file()
