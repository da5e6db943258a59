"""The compose files are valid (``docker-compose config``; no engine needed) and refuse to run
without the required secrets. .ci/run installs docker-compose, so CI never skips this."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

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
    assert r.returncode != 0 and "POSTGRES_PASSWORD" in (r.stderr + r.stdout)
