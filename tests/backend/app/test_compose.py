"""The compose files are valid (``docker-compose config``; no engine needed) and refuse to run
without the required secrets. .ci/run installs docker-compose, so CI never skips this."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml  # type: ignore[import-untyped]  # (schemathesis brings PyYAML)

ROOT = Path(__file__).resolve().parents[3]
SECRETS = {"POSTGRES_PASSWORD": "x", "REHAB_SECRET_KEY": "y", "REHAB_ADMIN_PASSWORD": "z"}


def _compose() -> str:
    exe = shutil.which("docker-compose")
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but docker-compose is not installed (.ci/run installs it)")
        pytest.skip("docker-compose not installed")
    return exe


def _config(*files: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    args = [_compose()]
    for f in files:
        args += ["-f", f]
    clean = {k: v for k, v in os.environ.items() if k not in SECRETS}
    return subprocess.run(
        [*args, "config", "-q"], cwd=ROOT, env={**clean, **env}, capture_output=True, text=True
    )


def test_compose_config_is_valid() -> None:
    assert _config("docker-compose.yml", env=SECRETS).returncode == 0
    can = _config(
        "docker-compose.yml",
        "docker-compose.can.yml",
        env={**SECRETS, "REHAB_COMMISSIONING_DIR": "/tmp"},
    )
    assert can.returncode == 0, can.stderr


def test_compose_refuses_missing_secrets() -> None:
    r = _config("docker-compose.yml", env={})
    assert r.returncode != 0
    assert "POSTGRES_PASSWORD" in (r.stderr + r.stdout)


def _resolved(*files: str, env: dict[str, str]) -> dict[str, Any]:
    args = [_compose()]
    for f in files:
        args += ["-f", f]
    clean = {k: v for k, v in os.environ.items() if k not in SECRETS}
    r = subprocess.run(
        [*args, "config"], cwd=ROOT, env={**clean, **env}, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    out: dict[str, Any] = yaml.safe_load(r.stdout)
    return out


def test_only_the_tls_proxy_is_published() -> None:
    """Issue 15, finding 7: TLS in the clinic deployment; the service behind the proxy."""
    cfg = _resolved("docker-compose.yml", env={**SECRETS, "REHAB_SITE": "rehab.clinic.example"})
    services = cfg["services"]
    published = {name for name, s in services.items() if s.get("ports")}
    assert published == {"proxy"}
    assert {int(p["target"]) for p in services["proxy"]["ports"]} == {443, 80}
    assert services["proxy"]["image"].startswith("caddy:")
    env = services["service"]["environment"]
    assert env["REHAB_COOKIE_SECURE"] == "true"
    assert env["REHAB_ALLOWED_ORIGINS"] == "https://rehab.clinic.example"
    subnet = cfg["networks"]["default"]["ipam"]["config"][0]["subnet"]
    assert env["REHAB_TRUSTED_PROXIES"] == subnet
    # The service's settings accept what compose gives it (Dockerfile: REHAB_HOST=0.0.0.0).
    from backend.app.settings import Settings

    s = Settings(
        host="0.0.0.0",
        robot="sim",
        cookie_secure=env["REHAB_COOKIE_SECURE"],
        allowed_origins=env["REHAB_ALLOWED_ORIGINS"],
        trusted_proxies=env["REHAB_TRUSTED_PROXIES"],
    )
    assert s.own_origins() == ("https://rehab.clinic.example",)
    assert s.cookie_secure
    # The e-stop gate: behind the proxy's /gate/ path, on the compose network only.
    assert (env["REHAB_GATE_PORT"], env["REHAB_GATE_URL"]) == ("8001", "/gate/estop")
    assert "8001" in [str(p) for p in services["service"]["expose"]]


def test_the_can_override_keeps_the_service_behind_the_proxy() -> None:
    env = {**SECRETS, "REHAB_COMMISSIONING_DIR": "/tmp"}
    cfg = _resolved("docker-compose.yml", "docker-compose.can.yml", env=env)
    service = cfg["services"]["service"]
    assert service["network_mode"] == "host"
    assert not service.get("ports")
    gateway = service["environment"]["REHAB_HOST"]
    assert gateway.startswith("172.28.0.")
    assert gateway != "0.0.0.0"
    assert cfg["services"]["proxy"]["environment"]["REHAB_UPSTREAM"] == f"{gateway}:8000"
    assert cfg["services"]["proxy"]["environment"]["REHAB_GATE_UPSTREAM"] == f"{gateway}:8001"
    db_ports = cfg["services"]["db"]["ports"]
    assert all(
        p.get("host_ip") == "127.0.0.1" if isinstance(p, dict) else p.startswith("127.0.0.1:")
        for p in db_ports
    )


def test_caddyfile_terminates_tls_with_hsts() -> None:
    text = (ROOT / "Caddyfile").read_text()
    assert "tls {$REHAB_TLS:internal}" in text
    assert 'Strict-Transport-Security "max-age=31536000"' in text
    assert "reverse_proxy {$REHAB_UPSTREAM:service:8000}" in text
    assert "handle /gate/* {\n\t\treverse_proxy {$REHAB_GATE_UPSTREAM:service:8001}" in text
    assert "redir https://" in text


def test_the_image_refuses_to_start_without_allowed_origins() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "REHAB_HOST=0.0.0.0" in dockerfile
    from pydantic import ValidationError

    from backend.app.settings import Settings

    with pytest.raises(ValidationError, match="REHAB_ALLOWED_ORIGINS"):
        Settings(host="0.0.0.0", robot="sim")
