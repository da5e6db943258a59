"""Run the service: ``python -m backend`` (layer: backend app start-up).

Settings come from ``REHAB_*`` environment variables (see backend/app/settings.py).
"""

from __future__ import annotations

import argparse
import logging

import uvicorn

from backend.app.main import create_app
from backend.app.settings import Settings


def main(argv: list[str] | None = None) -> None:
    """Parse the command line, read the settings once, and serve."""
    parser = argparse.ArgumentParser(
        prog="python -m backend",
        description="Run the therapist service on the simulated arm (API docs at /docs).",
    )
    parser.add_argument("--host", help="bind address (default 127.0.0.1, or REHAB_HOST)")
    parser.add_argument("--port", type=int, help="port (default 8000, or REHAB_PORT)")
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    settings = Settings(**overrides)
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    logging.getLogger(__name__).info(
        "serving on http://%s:%d (docs at /docs)", settings.host, settings.port
    )
    uvicorn.run(
        create_app(settings, freeze_heap=True),
        host=settings.host,
        port=settings.port,
        log_level="info",
        # The C parser: ~30 % more REST requests per second than h11 on the 2-vCPU target
        # (benchmarks/service.py, 20 closed-loop clients).
        http="httptools",
        # X-Forwarded-For/-Proto only from the configured reverse proxies (uvicorn's own
        # default trusts 127.0.0.1, so anything on the host could spoof a client address).
        proxy_headers=bool(settings.trusted_proxies),
        forwarded_allow_ips=list(settings.trusted_proxies),
    )


if __name__ == "__main__":
    main()
