"""The e-stop gate: the software e-stop on a path of its own, out of the web service's way
(layer: backend gate; issue 15).

A flood of requests can keep the web service's event loop busy for hundreds of milliseconds
(its work per request is parsing, validation, the database); an e-stop waiting in that queue
waits with it. The gate is a small process of its own, started by the service beside the
control process: it listens on its own port, does nothing but verify an e-stop capability
(a short signed token the service gives every logged-in page) and set the control process's
shared e-stop flag, which the control loop reads at the start of every cycle. The session
page sends its e-stop to the gate *and* to the service's route at the same time; whichever
arrives first stops the arm, the route then records the session's stop (the second is a
no-op for the arm). See the README's "e-stop gate" section for figures.

* :mod:`backend.gate.capability`: the e-stop capability (issue, verify).
* :mod:`backend.gate.app`: the gate's ASGI app and its process entry point.
"""

from backend.gate.capability import (
    CAPABILITY_TTL_S,
    CapabilityError,
    gate_key,
    issue_capability,
    verify_capability,
)

__all__ = [
    "CAPABILITY_TTL_S",
    "CapabilityError",
    "gate_key",
    "issue_capability",
    "verify_capability",
]
