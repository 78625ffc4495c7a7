"""docker-compose.yml describes the production shape, and it agrees with the code and the docs (README.md, docs/).

No Docker engine is needed: the file is read as YAML and checked against the CLI (its commands must parse) and
the settings (every variable it sets is one, and every setting is documented). Where `docker compose` works,
it validates the file too.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from server.cli import app as cli
from server.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]


def _env(service: str) -> dict[str, str]:
    return {k: str(v) for k, v in (SERVICES[service].get("environment") or {}).items()}


def test_services_volumes_and_health_checks() -> None:
    assert set(SERVICES) == {"migrate", "api", "worker", "postgres", "redis"}
    for name in ("api", "worker", "postgres", "redis"):
        assert SERVICES[name]["healthcheck"]["test"], name
    worker = SERVICES["worker"]
    assert "container_name" not in worker and "ports" not in worker  # `--scale worker=N` needs both absent
    for name in ("api", "worker"):
        service = SERVICES[name]
        assert "data:/data" in service["volumes"] and _env(name)["DISCERN_DATA_DIR"] == "/data"
        assert service["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
        assert {"postgres", "redis"} <= set(service["depends_on"])
        assert "@postgres:5432/" in _env(name)["DISCERN_DATABASE_URL"]
        assert _env(name)["DISCERN_REDIS_URL"].startswith("redis://redis:6379")
        assert _env(name).get("DISCERN_AUTH_ENABLED", "true") != "false"
    assert "db:/var/lib/postgresql/data" in SERVICES["postgres"]["volumes"]
    assert set(COMPOSE["volumes"]) == {"data", "db", "queue"}
    assert SERVICES["api"]["command"][-1] == "--no-worker"  # workers run as their own service


@pytest.mark.parametrize("service", ["migrate", "api", "worker"])
def test_commands_are_real_cli_commands(service: str) -> None:
    command = SERVICES[service]["command"]
    assert command[0] == "discern"
    result = CliRunner().invoke(cli, [*command[1:], "--help"])  # options before --help must parse
    assert result.exit_code == 0, result.output
    health = SERVICES[service].get("healthcheck", {}).get("test", [])
    if health[1:2] == ["discern"]:
        assert CliRunner().invoke(cli, [*health[2:], "--help"]).exit_code == 0


def test_every_setting_is_a_documented_setting() -> None:
    readme = "\n".join(path.read_text() for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))])
    fields = {f"DISCERN_{name.upper()}" for name in Settings.model_fields}
    undocumented = sorted(v for v in fields if v not in readme)
    assert not undocumented, f"settings missing from the README and docs/: {undocumented}"
    used = {v for name in ("migrate", "api", "worker") for v in _env(name)}
    assert used <= fields, used - fields
    for variable in re.findall(r"\$\{([A-Z_]+)", (ROOT / "docker-compose.yml").read_text()):
        assert variable in readme, f"compose variable {variable} is not documented in the README or docs/"


def test_the_image_installs_every_package() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    for pattern in packages["include"]:
        assert f"COPY {pattern.rstrip('*')} " in dockerfile, pattern
    assert dockerfile.index("torch==") < dockerfile.index("pip install .")  # the CPU build first


def test_docker_compose_accepts_it() -> None:
    docker = shutil.which("docker")
    probe = subprocess.run([docker, "compose", "version"], check=False, capture_output=True) if docker else None
    if probe is None or probe.returncode != 0:
        pytest.skip("no `docker compose` on this machine; the checks above read the file instead")
    result = subprocess.run([docker, "compose", "-f", str(ROOT / "docker-compose.yml"), "config", "--quiet"],
                            check=False, capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr
