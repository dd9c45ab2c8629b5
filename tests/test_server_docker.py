"""docker/: no Docker engine runs here, so check what the Dockerfile and compose file rely on —
the files they copy exist, the entry command is this package's, and ports and environment
variables agree with each other and with the settings the app reads."""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"


def _instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of a Dockerfile, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", path.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


@pytest.fixture(scope="module")
def dockerfile() -> list[tuple[str, str]]:
    return _instructions(DOCKER / "Dockerfile")


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def _env(dockerfile: list[tuple[str, str]]) -> dict[str, str]:
    env: dict[str, str] = {}
    for word, rest in dockerfile:
        if word == "ENV":
            for item in shlex.split(rest):
                k, _, v = item.partition("=")
                env[k] = v
    return env


def _exec_form(rest: str) -> list[str]:
    import json

    return json.loads(rest)


def test_dockerfile_copies_files_that_exist(compose, dockerfile) -> None:
    build = compose["services"]["app"]["build"]
    context = (DOCKER / build["context"]).resolve()
    assert context == ROOT and (context / build["dockerfile"]).is_file()
    copies = [shlex.split(rest) for word, rest in dockerfile if word == "COPY"]
    assert copies
    for *sources, _dest in copies:
        for src in sources:
            assert (context / src).exists(), f"the Dockerfile copies {src}, which does not exist"
    # everything the package build needs is copied
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    copied = {Path(s).parts[0] for *srcs, _ in copies for s in srcs}
    for pattern in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]:
        assert pattern.rstrip("*") in copied, pattern
    assert pyproject["project"]["readme"] in copied
    if (ROOT / "web" / "index.html").exists():  # the dashboard, served from beside the package
        assert "web" in copied


def test_entry_command_is_phri_serve_after_migrations(dockerfile) -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"]["phri"] == "server.cli:main"
    entry = _exec_form(next(r for w, r in dockerfile if w == "ENTRYPOINT"))
    cmd = _exec_form(next(r for w, r in dockerfile if w == "CMD"))
    assert cmd == ["phri", "serve"]
    copied_to = {shlex.split(r)[-1]: shlex.split(r)[0] for w, r in dockerfile if w == "COPY"}
    script = ROOT / copied_to[f"/usr/local/bin/{entry[0]}"]
    text = script.read_text()
    assert text.startswith("#!/bin/sh") and script.stat().st_mode & 0o111
    assert "phri db upgrade" in text and 'exec "$@"' in text
    # the commands exist in our CLI
    from server.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["serve"]).command == "serve"
    assert parser.parse_args(["db", "upgrade"]).db_command == "upgrade"


def test_ports_agree(dockerfile, compose) -> None:
    env = _env(dockerfile)
    exposed = {int(p) for w, r in dockerfile if w == "EXPOSE" for p in r.split()}
    app = compose["services"]["app"]
    app_env = {k: str(v) for k, v in app["environment"].items()}
    port, viser = int(app_env["PHRI_PORT"]), int(app_env["PHRI_VISER_PORT"])
    assert port == int(env["PHRI_PORT"]) and viser == int(env["PHRI_VISER_PORT"])
    assert {port, viser} <= exposed
    container_ports = {int(p.rsplit(":", 1)[1]) for p in app["ports"]}
    assert container_ports == {port, viser}
    assert app_env["PHRI_HOST"] == env["PHRI_HOST"] == "0.0.0.0"  # reachable from outside the container
    for check in (next(r for w, r in dockerfile if w == "HEALTHCHECK"), " ".join(app["healthcheck"]["test"])):
        assert f"127.0.0.1:{port}/api/v1/health" in check


def test_environment_variables_are_settings_the_app_reads(dockerfile, compose) -> None:
    from server.config import Settings

    fields = {f"PHRI_{name.upper()}" for name in Settings.model_fields}
    used = set(_env(dockerfile)) | set(compose["services"]["app"]["environment"])
    phri = {v for v in used if v.startswith("PHRI_")}
    assert phri and phri <= fields, phri - fields
    # and the values parse
    values = {k: v for k, v in compose["services"]["app"]["environment"].items() if "${" not in str(v)}
    Settings(**{k.removeprefix("PHRI_").lower(): v for k, v in values.items() if k.startswith("PHRI_")})


def test_compose_runs_the_app_on_postgresql_with_a_volume_and_health_checks(compose) -> None:
    db, app = compose["services"]["db"], compose["services"]["app"]
    assert db["image"].startswith("postgres:")
    assert "healthcheck" in db and "pg_isready" in " ".join(db["healthcheck"]["test"])
    assert app["depends_on"]["db"]["condition"] == "service_healthy"
    volume = db["volumes"][0].split(":")[0]
    assert volume in compose["volumes"]  # a named volume, not a bind mount
    for v in app["volumes"]:
        assert v.split(":")[0] in compose["volumes"]
    url = app["environment"]["PHRI_DATABASE_URL"]
    m = re.fullmatch(r"postgresql\+psycopg://(\w+):\$\{(\w+)\}@(\w+):(\d+)/(\w+)", url)
    assert m, url
    user, password_var, host, port, name = m.groups()
    assert (user, host, port, name) == (
        db["environment"]["POSTGRES_USER"],
        "db",
        "5432",
        db["environment"]["POSTGRES_DB"],
    )
    assert password_var in db["environment"]["POSTGRES_PASSWORD"]
    from sqlalchemy.engine import make_url

    assert make_url(url.replace("${POSTGRES_PASSWORD}", "x")).get_dialect().driver == "psycopg"


def test_env_example_defines_every_variable_compose_uses() -> None:
    text = (DOCKER / "compose.yaml").read_text()
    used = set(re.findall(r"\$\{(\w+)", text))
    example = {
        line.split("=", 1)[0]
        for line in (DOCKER / ".env.example").read_text().splitlines()
        if line and not line.startswith("#")
    }
    assert used <= example, used - example


def test_deploy_guide_names_the_real_commands() -> None:
    guide = (ROOT / "docs" / "deploy.md").read_text()
    assert "docker compose -f docker/compose.yaml" in guide and "docker/.env.example" in guide
    assert "phri create-user" in guide and "/api/v1/health" in guide
