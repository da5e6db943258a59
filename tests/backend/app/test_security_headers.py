"""Security headers on every response (issue 15, finding 6): a CSP under which an injected
inline script does not run, framing only by this origin, nosniff, Referrer-Policy."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient

from backend.app.middleware import content_security_policy

PATHS = (
    "/",
    "/app/styles.css",
    "/app/js/main.js",
    "/docs",
    "/redoc",
    "/openapi.json",
    "/api/health",
    "/api/patients",
    "/api/nope",
)


def _script_src(csp: str) -> str:
    (directive,) = [d.strip() for d in csp.split(";") if d.strip().startswith("script-src")]
    return directive


def test_every_response_carries_the_headers(client: TestClient) -> None:
    for path in PATHS:
        r = client.get(path)
        h = r.headers
        assert h["x-content-type-options"] == "nosniff", path
        assert h["x-frame-options"] == "SAMEORIGIN", path
        assert h["referrer-policy"] == "same-origin", path
        csp = h["content-security-policy"]
        assert "frame-ancestors 'self'" in csp, path
        assert "object-src 'none'" in csp, path
        assert "unsafe-inline" not in _script_src(csp), path
        assert "unsafe-eval" not in csp, path
        assert "strict-transport-security" not in h  # plain HTTP on loopback


def test_refusals_carry_them_too(client: TestClient) -> None:
    r = client.post("/api/stiffness/map", content=b"x" * 100_000)
    assert r.status_code == 413
    assert "content-security-policy" in r.headers
    r = client.post("/api/patients", json={}, headers={"Origin": "http://evil.example"})
    assert "content-security-policy" in r.headers


def test_docs_inline_script_is_allowed_by_its_hash_only(client: TestClient) -> None:
    r = client.get("/docs")
    inline = re.findall(r"<script>(.*?)</script>", r.text, re.S)
    assert inline, "the offline docs page has an inline start-up script"
    assert r.headers["content-security-policy"] == content_security_policy(
        [s.encode() for s in inline]
    )
    assert "'sha256-" not in client.get("/").headers["content-security-policy"]


def test_dashboard_page_has_no_inline_script(client: TestClient) -> None:
    html = client.get("/").text
    assert re.findall(r"<script(?![^>]*\bsrc=)[^>]*>", html) == []
    assert not re.search(r"\son[a-z]+=", html)  # no inline event handlers either


def test_hsts_behind_https(tmp_path: object) -> None:
    from pathlib import Path

    from backend.app.main import create_app
    from tests.backend.app.conftest import make_settings

    assert isinstance(tmp_path, Path)
    with TestClient(create_app(make_settings(tmp_path, cookie_secure=True))) as c:
        assert c.get("/api/health").headers["strict-transport-security"].startswith("max-age=")


def _connect_src(csp: str) -> str:
    (directive,) = [d.strip() for d in csp.split(";") if d.strip().startswith("connect-src")]
    return directive


def test_pages_may_reach_the_estop_gate_on_their_own_host_only(tmp_path: Path) -> None:
    """With the e-stop gate on (its own port), connect-src adds exactly that port on the host
    the page was loaded from; a Host header that is not a plain host name adds nothing; with
    the gate behind a proxy path (``gate_url``) or off, connect-src is this origin only."""
    from backend.app.main import create_app
    from tests.backend.app.conftest import make_settings

    def src(c: TestClient, host: str = "testserver") -> str:
        return _connect_src(c.get("/", headers={"Host": host}).headers["content-security-policy"])

    # (no lifespan: headers only)
    on = TestClient(create_app(make_settings(tmp_path / "a", gate_enabled=True, gate_port=8123)))
    assert src(on, "rehab.clinic.lan:8000") == "connect-src 'self' http://rehab.clinic.lan:8123"
    assert src(on, "evil.example/x y") == "connect-src 'self'"
    off = TestClient(create_app(make_settings(tmp_path / "b", gate_enabled=False)))
    assert src(off) == "connect-src 'self'"
    proxied = make_settings(tmp_path / "c", gate_enabled=True, gate_url="/gate/estop")
    assert src(TestClient(create_app(proxied))) == "connect-src 'self'"
