"""``docker-compose.yml`` checked without Docker (none runs here): it validates against the
Compose Specification's own JSON Schema (tests/data/compose-spec, from compose-spec/
compose-spec, Apache-2.0), and it agrees with the code it starts -- every ``HDMAP_*``
variable is a setting, every ``hdmap`` command exists, the bucket MinIO gets is the one the
service writes to, Redis keeps its queue on disk, the workers take the queues that exist."""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml
from typer.testing import CliRunner

from hdmap.cli import app as cli
from hdmap.config import Settings

REPO = Path(__file__).resolve().parents[2]
SPEC = REPO / "tests" / "data" / "compose-spec" / "compose-spec.json"


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    return doc


def _argv(cmd: str | list[str]) -> list[str]:
    return shlex.split(cmd) if isinstance(cmd, str) else list(cmd)


def test_valid_against_the_compose_specification(compose: dict[str, Any]) -> None:
    schema = json.loads(SPEC.read_text())
    jsonschema.Draft7Validator(schema).validate(compose)
    # and the schema is strict enough to catch a typo
    bad = {**compose, "services": {**compose["services"], "api": {
        **compose["services"]["api"], "dependson": {}}}}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft7Validator(schema).validate(bad)


def test_the_services_of_the_full_stack(compose: dict[str, Any]) -> None:
    s = compose["services"]
    assert {"db", "redis", "minio", "buckets", "migrate", "api", "perception", "mapping",
            "flower"} <= set(s)
    redis = _argv(s["redis"]["command"])
    assert redis[redis.index("--appendonly") + 1] == "yes"
    assert redis[redis.index("--maxmemory-policy") + 1] == "noeviction"
    assert "postgis" in s["db"]["image"]


def test_every_hdmap_variable_is_a_setting(compose: dict[str, Any]) -> None:
    fields = set(Settings.model_fields)
    for name, svc in compose["services"].items():
        for var in (svc.get("environment") or {}):
            if var.startswith("HDMAP_"):
                assert var[6:].lower() in fields, f"{name}: {var} is no setting"
    env = compose["x-hdmap-env"]
    Settings(**{k[6:].lower(): v for k, v in env.items()})  # and the values parse


def test_the_bucket_and_credentials_agree(compose: dict[str, Any]) -> None:
    env = compose["x-hdmap-env"]
    minio = compose["services"]["minio"]["environment"]
    assert (env["HDMAP_S3_ACCESS_KEY"], env["HDMAP_S3_SECRET_KEY"]) == (
        minio["MINIO_ROOT_USER"], minio["MINIO_ROOT_PASSWORD"])
    script = " ".join(_argv(compose["services"]["buckets"]["command"]))
    assert f"local/{env['HDMAP_S3_BUCKET']}" in script
    assert env["HDMAP_S3_ENDPOINT_URL"] == "http://minio:9000"


def test_every_hdmap_command_exists_and_workers_take_real_queues(
        compose: dict[str, Any]) -> None:
    runner = CliRunner()
    queues: set[str] = set()
    for name, svc in compose["services"].items():
        if "command" not in svc or svc.get("image"):
            continue
        argv = _argv(svc["command"])
        if argv[0] == "celery":
            assert argv[argv.index("-A") + 1] == "workers.app"
            continue
        assert argv[0] == "hdmap", name
        sub = [a for a in argv[1:] if not a.startswith("-")][:2]
        # the subcommand exists and takes these options (--help stops before running it)
        opts = [a for a in argv[1:] if a.startswith("--")]
        out = runner.invoke(cli, [*sub[: 2 if sub[0] in ("db", "map", "keys") else 1],
                                  "--help"])
        assert out.exit_code == 0, (name, out.output)
        for o in opts:
            assert o in out.output, f"{name}: {o} is not an option of hdmap {' '.join(sub)}"
        if sub[0] == "worker":
            queues |= set(argv[argv.index("--queues") + 1].split(","))
    from workers.app import QUEUES

    assert queues == set(QUEUES)
