"""Standalone demo of the live view: ``python -m backend.viewer --demo`` (layer: backend viewer).

Runs the viewer on a simulated moving arm behind the authenticating proxy on 127.0.0.1, without
the service. Open ``http://127.0.0.1:PORT/login`` (controlling therapist) or ``/login-viewer``
(view only).
"""

from __future__ import annotations

import argparse
import logging

import uvicorn

from backend.viewer.demo import DemoArm, create_demo_app


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and serve the demo on loopback."""
    parser = argparse.ArgumentParser(prog="python -m backend.viewer", description=__doc__)
    parser.add_argument("--demo", action="store_true", help="run on a simulated moving arm")
    parser.add_argument("--port", type=int, default=8790, help="port on 127.0.0.1 (8790)")
    parser.add_argument(
        "--exercise", action="store_true", help="run a looping reaching exercise about p0"
    )
    args = parser.parse_args(argv)
    if not args.demo:
        parser.error("only --demo is available standalone; the service mounts the viewer itself")
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    origins = (f"http://127.0.0.1:{args.port}", f"http://localhost:{args.port}")
    app, _, _ = create_demo_app(DemoArm(exercise=args.exercise), allowed_origins=origins)
    logging.getLogger(__name__).info(
        "open http://127.0.0.1:%d/login (therapist) or /login-viewer (view only)", args.port
    )
    uvicorn.run(app, host="127.0.0.1", port=args.port, log_level="info")


if __name__ == "__main__":
    main()
