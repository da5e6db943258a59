"""Service settings (layer: backend app edge). Read once at start-up, then passed down.

Every setting comes from an environment variable with the prefix ``REHAB_`` (for example
``REHAB_PORT=8001``) or from the keyword arguments of :class:`Settings`.

Unsafe values are refused when the object is built: outside the simulator the secret key must
be given and at least 32 bytes long; a real CAN bus needs the commissioning (calibration and
limits) file, which is read and checked here (:mod:`backend.app.commissioning`: an error names
the field). In the simulator a missing key is replaced at start-up by an ephemeral random one
(tokens then do not survive a restart; the log says so).
"""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated, Self

from pydantic import BeforeValidator, Field, PrivateAttr, SecretStr, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from backend.app.commissioning import Commissioning, CommissioningError, read_commissioning
from backend.stiffness import AK70_10, ClinicCaps, MotorLimits
from hardware.arm import ArmGeometry

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]

MIN_SECRET_BYTES = 32
_WILDCARD_HOSTS = {"0.0.0.0", "::", ""}


def _comma_list(value: object) -> object:
    """``a,b`` (an environment variable) -> ``("a", "b")``; a sequence passes unchanged."""
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    return value


CommaList = Annotated[tuple[str, ...], NoDecode, BeforeValidator(_comma_list)]
_KNOWN_DEFAULTS = {"changeme", "secret", "change-me", "changethis", "default"}


class RobotMode(enum.StrEnum):
    """Which arm the control process drives."""

    SIM = "sim"
    """The simulated arm (firmware twins on a virtual CAN bus); the default."""
    CAN = "can"
    """The real arm on a CAN interface."""
    DISABLED = "disabled"
    """No control process (tests, researchers' read-only installs): session control is 503."""


class Settings(BaseSettings):
    """Typed service settings; unsafe values are refused when the object is built."""

    model_config = SettingsConfigDict(env_prefix="REHAB_", extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)

    # The e-stop gate (backend.gate): the software e-stop on a process and port of its own.
    gate_enabled: bool = True
    gate_port: int | None = Field(default=None, ge=1, le=65535)
    """Where the gate listens (on ``host``); default: the service's port + 1."""
    gate_url: str | None = None
    """The gate's e-stop URL as browsers reach it, when a proxy routes it (e.g. ``/gate/estop``
    behind the clinic's TLS proxy); default: the page's own host, port ``gate_port``."""
    gate_nice: int = Field(default=0, ge=-20, le=19)
    """The gate's niceness (below 0 needs CAP_SYS_NICE; refused: normal priority). Default 0:
    measured, a gate at -10 that is itself flooded takes more from everything else than it
    gains (``benchmarks/security_flood.py --via gate --gate-nice``, README)."""

    # Robot.
    robot: RobotMode = RobotMode.SIM
    can_interface: str = "socketcan"
    can_channel: str = "can0"
    commissioning_file: Path | None = Field(
        default=None,
        description="JSON with the arm's calibration and clinic limits; required for robot=can",
    )
    control_rate_hz: Annotated[float, Field(ge=100, le=1000, allow_inf_nan=False)] = 500.0
    sim_tolerate_stalls: bool = False
    """Simulator only (tests on a loaded machine): loop stalls and overruns do not latch a fault.
    Refused with robot=can."""
    control_heartbeat_period_s: PositiveFloat = 0.1
    lease_timeout_s: Annotated[float, Field(gt=0.5, le=60, allow_inf_nan=False)] = 5.0
    created_session_timeout_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1800.0
    """A session nobody calibrated for this long is ended (so none is left ``created``)."""
    control_restart_delay_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 1.0
    """The wait before a new control process is started when one ended unexpectedly; it
    doubles with each failure in a row (1 s, 2 s, 4 s …) up to ``control_restart_delay_max_s``."""
    control_restart_delay_max_s: Annotated[float, Field(gt=0, le=600, allow_inf_nan=False)] = 30.0
    control_stable_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 60.0
    """A control process that ran this long before it ended resets the count of failures."""
    live_rate_hz: Annotated[float, Field(gt=0, le=200, allow_inf_nan=False)] = 50.0
    chunk_period_s: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] = 1.0
    worker_threads: Annotated[int, Field(ge=4, le=40)] = 16
    """Threads that run the blocking routes (database work). Fewer threads leave the event
    loop, which sends the live stream and the e-stop, a larger share of the interpreter when
    REST clients saturate the service: with 20 closed-loop REST clients and 20 viewers
    (benchmarks/service.py, 2 vCPUs) the slowest viewer got 45-48 Hz with 40 threads, 49-50 Hz
    with 16 (the REST rate the same) and with 8 (the REST rate ~15 % lower)."""
    viewer: bool = True
    """Serve the live 3D view at ``/viewer/`` (viser on loopback, behind the login). It runs
    only when there is a robot (``robot`` sim or can)."""
    viewer_frame_rate_hz: Annotated[float, Field(ge=30, le=60, allow_inf_nan=False)] = 40.0

    # Persistence: SQLite in data_dir unless database_url is given (postgresql+psycopg://...).
    data_dir: Path = Path("data")
    database_url: SecretStr | None = None

    # The dashboard's files (frontend/ of this repository; no build step).
    frontend_dir: Path = Path(__file__).resolve().parents[2] / "frontend"

    # Accounts.
    secret_key: SecretStr | None = None
    admin_username: str = Field(default="admin", min_length=3, max_length=64)
    admin_password: SecretStr | None = None
    access_token_ttl_s: Annotated[int, Field(ge=60, le=3600)] = 15 * 60
    api_token_ttl_days: Annotated[int, Field(ge=1, le=730)] = 180
    cookie_secure: bool = False
    """Mark the session cookie ``Secure`` (set it behind HTTPS; the loopback default is HTTP)."""
    allowed_origins: CommaList = ()
    """Origins (``scheme://host[:port]``, comma-separated in ``REHAB_ALLOWED_ORIGINS``) a browser
    may use this service from, besides its own loopback address: cookie-authenticated changes,
    the live WebSocket and the 3D view accept only these. Required when the service listens on
    every interface (``host`` 0.0.0.0), where its own address says nothing about the name the
    browsers use."""
    trusted_proxies: CommaList = ()
    """Addresses of reverse proxies whose ``X-Forwarded-For``/``-Proto`` are believed (uvicorn's
    ``forwarded_allow_ips``; compose: the TLS proxy). Empty: no forwarding header is trusted."""
    login_attempts_per_minute: Annotated[int, Field(ge=1, le=1000)] = 10
    """Free failed log-ins per account and client before the back-off starts (per minute of
    quiet, one is forgiven); see :class:`backend.app.security.LoginThrottle`."""
    login_global_failures_per_minute: Annotated[int, Field(ge=1, le=100_000)] = 300
    """Failed log-ins per minute across all clients above which clients with recent failures
    wait; a client without failures is never held back by it."""
    max_body_bytes: Annotated[int, Field(ge=1024, le=64 << 20)] = 64 * 1024
    """Largest request body any route accepts (bytes); larger ones get 413 before parsing."""
    public_maps_in_flight: Annotated[int, Field(ge=1, le=16)] = 1
    """Workspace maps (the public ``POST /api/stiffness/maps``) computed at once; one more
    gets 503. Each client may have one in flight."""
    public_map_requests_per_minute: Annotated[int, Field(ge=1, le=100_000)] = 600
    """Public stiffness-calculator requests per client and minute (the rest get 429)."""
    live_connections_per_user: Annotated[int, Field(ge=1, le=100)] = 8
    """Live-stream WebSockets one user may hold open at once."""
    max_concurrent_verifies: Annotated[int, Field(ge=1, le=16)] = 2
    argon2_time_cost: Annotated[int, Field(ge=1, le=10)] = 3
    argon2_memory_kib: Annotated[int, Field(ge=8, le=1 << 20)] = 64 * 1024

    # Arm geometry (SI).
    l1_m: PositiveFloat = 0.275
    l2_m: PositiveFloat = 0.240

    # Actuator limits (AK70-10 defaults) and clinic caps.
    kp_max_nm_per_rad: PositiveFloat = AK70_10.kp_max_nm_per_rad
    kd_max_nms_per_rad: PositiveFloat = AK70_10.kd_max_nms_per_rad
    torque_peak_nm: PositiveFloat = AK70_10.torque_peak_nm
    torque_continuous_nm: PositiveFloat | None = None
    clinic_k_max_n_per_m: PositiveFloat = ClinicCaps().k_max_n_per_m
    clinic_force_max_n: PositiveFloat = ClinicCaps().force_max_n
    clinic_min_singularity_margin_rad: PositiveFloat = ClinicCaps().min_singularity_margin_rad

    # Largest workspace map the REST API computes in one request (grid points).
    max_map_points: int = Field(default=40_000, ge=1, le=1_000_000)

    _commissioning: Commissioning | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _refuse_unsafe(self) -> Self:
        key = None if self.secret_key is None else self.secret_key.get_secret_value()
        if key is not None and (
            len(key.encode()) < MIN_SECRET_BYTES or key.lower() in _KNOWN_DEFAULTS
        ):
            raise ValueError(
                f"REHAB_SECRET_KEY must be at least {MIN_SECRET_BYTES} random bytes "
                "(e.g. `python -c 'import secrets; print(secrets.token_urlsafe(48))'`)"
            )
        if key is None and self.robot is not RobotMode.SIM:
            raise ValueError(
                "REHAB_SECRET_KEY is required outside the simulator (robot=sim generates an "
                "ephemeral one)"
            )
        if self.robot is RobotMode.CAN and self.sim_tolerate_stalls:
            raise ValueError("sim_tolerate_stalls is for the simulator only")
        if self.robot is RobotMode.CAN and self.commissioning_file is None:
            raise ValueError(
                "robot=can needs REHAB_COMMISSIONING_FILE (the arm's calibration and limits)"
            )
        if self.robot is RobotMode.CAN and not self.commissioning_file_exists():
            raise ValueError(f"REHAB_COMMISSIONING_FILE {self.commissioning_file} does not exist")
        if self.host in _WILDCARD_HOSTS and not self.allowed_origins:
            raise ValueError(
                f"REHAB_HOST={self.host or '(all)'} listens on every interface: set "
                "REHAB_ALLOWED_ORIGINS to the address(es) browsers use to reach the service "
                "(e.g. https://rehab.clinic.example), comma-separated"
            )
        for origin in self.allowed_origins:
            if not origin.startswith(("http://", "https://")) or origin.rstrip("/").count("/") != 2:
                raise ValueError(
                    f"REHAB_ALLOWED_ORIGINS: {origin!r} is not an origin "
                    "(scheme://host[:port], no path)"
                )
        pw = self.admin_password
        if pw is not None and len(pw.get_secret_value()) < 12:
            raise ValueError("REHAB_ADMIN_PASSWORD must be at least 12 characters")
        return self

    @model_validator(mode="after")
    def _check_commissioning(self) -> Self:
        """robot=can: read and check the commissioning file once (an error names the field)."""
        if self.robot is RobotMode.CAN and self.commissioning_file is not None:
            try:
                self._commissioning = read_commissioning(self.commissioning_file)
            except CommissioningError as exc:
                raise ValueError(f"REHAB_COMMISSIONING_FILE {exc}") from exc
        return self

    @property
    def commissioning(self) -> Commissioning | None:
        """The checked commissioning file (robot=can), else None."""
        return self._commissioning

    def commissioning_file_exists(self) -> bool:
        """Whether the commissioning file is given and exists."""
        return self.commissioning_file is not None and self.commissioning_file.is_file()

    def resolved_database_url(self) -> str:
        """The database URL: the configured one, else SQLite in ``data_dir``."""
        if self.database_url is not None:
            return self.database_url.get_secret_value()
        return f"sqlite:///{(self.data_dir / 'rehab.sqlite3').resolve()}"

    def own_origins(self) -> tuple[str, ...]:
        """Origins a browser may use this service from (cookie-authenticated changes, the live
        WebSocket, the 3D view): this server's own address (both loopback names when it
        listens on loopback; none when it listens on every interface), plus the configured."""
        if self.host in _WILDCARD_HOSTS:
            hosts: set[str] = set()
        elif self.host in ("127.0.0.1", "localhost"):
            hosts = {self.host, "127.0.0.1", "localhost"}
        else:
            hosts = {self.host}
        own = tuple(f"http://{h}:{self.port}" for h in sorted(hosts))
        return own + tuple(o.rstrip("/") for o in self.allowed_origins)

    def resolved_gate_port(self) -> int:
        """The gate's port: ``gate_port``, or the service's port + 1."""
        return self.gate_port if self.gate_port is not None else self.port % 65535 + 1

    def geometry(self) -> ArmGeometry:
        """The arm geometry these settings describe."""
        return ArmGeometry(l1_m=self.l1_m, l2_m=self.l2_m)

    def motor_limits(self) -> tuple[MotorLimits, MotorLimits]:
        """Both actuators' limits."""
        m = MotorLimits(
            kp_max_nm_per_rad=self.kp_max_nm_per_rad,
            kd_max_nms_per_rad=self.kd_max_nms_per_rad,
            torque_peak_nm=self.torque_peak_nm,
            torque_continuous_nm=self.torque_continuous_nm,
        )
        return (m, m)

    def clinic_caps(self) -> ClinicCaps:
        """The clinic-wide caps."""
        return ClinicCaps(
            k_max_n_per_m=self.clinic_k_max_n_per_m,
            force_max_n=self.clinic_force_max_n,
            min_singularity_margin_rad=self.clinic_min_singularity_margin_rad,
        )
