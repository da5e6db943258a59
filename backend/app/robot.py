"""The service's view of the robot: a thin port over the control process (layer: backend app).

Routes and the session manager talk to a :class:`RobotPort`; only :func:`make_robot` (called by
the app's lifespan) knows the control package. The service never builds CAN frames: every
action is an IPC command to the control process, which owns the bus and all safety checks.

Implementations: :class:`ControlRobot` (the control process through its ``ControlClient``,
simulated arm or real CAN, supervised by :class:`~backend.app.control_watch.ControlWatch`:
a process that ends is noticed at once, its last state is marked stale, an alarm latches and
a new process is started with back-off) and :class:`DisabledRobot` (no arm: every action
raises :class:`RobotUnavailableError`).

Every command returns its :data:`CommandId`; the events that answer it (its acknowledgement
or its refusal) carry that id, and everything typed crosses the port as the control process's
own enums (:class:`ControlMode`, :class:`EventKind`, :class:`FaultCode`, :class:`Refusal`,
:class:`ExercisePhase`): the service matches ids and enums, never a message's text.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, NoReturn, Protocol

import numpy as np
from numpy.typing import NDArray

from backend.app.control_watch import LinkState, RobotLink
from backend.app.robot_config import control_config as _control_config
from backend.app.settings import RobotMode, Settings
from backend.control.controllers import ControlMode
from backend.control.messages import (
    CommandId,
    DeviceEStopState,
    EventKind,
    ExercisePhase,
    FaultCode,
    Refusal,
)
from backend.exercises import ExerciseSpec, VirtualPatientParams

if TYPE_CHECKING:
    from backend.control import ControlClient
    from backend.control.messages import Command, ExerciseStatus

__all__ = [
    "STIFFNESS_MODES",
    "CommandId",
    "ControlMode",
    "ControlRobot",
    "DeviceEStopState",
    "DisabledRobot",
    "EventKind",
    "ExercisePhase",
    "FaultCode",
    "Refusal",
    "RobotAlarm",
    "RobotEvent",
    "RobotLink",
    "RobotPort",
    "RobotPrescription",
    "RobotState",
    "RobotUnavailableError",
    "make_robot",
]

_log = logging.getLogger(__name__)

Pair = tuple[float, float]

STIFFNESS_MODES = frozenset({ControlMode.STIFFNESS_KP, ControlMode.STIFFNESS_HYBRID})
"""The modes that render a stiffness prescription."""


class RobotUnavailableError(RuntimeError):
    """The robot is disabled in this installation, or the control process is not running."""


@dataclass(frozen=True, slots=True)
class RobotPrescription:
    """What the control process needs to render a prescription (SI, base frame)."""

    q0_rad: Pair
    k_n_per_m: tuple[Pair, Pair]
    method: str
    kp_nm_per_rad: Pair
    kd_nms_per_rad: Pair
    d_m: Pair


@dataclass(frozen=True, slots=True)
class RobotLimits:
    """Per-patient limits sent to the control process (None keeps the clinic's)."""

    force_max_n: float | None = None
    q_min_rad: Pair | None = None
    q_max_rad: Pair | None = None


@dataclass(frozen=True, slots=True)
class RobotAlarm:
    """A latched fault (shown until acknowledged)."""

    code: FaultCode
    message: str


@dataclass(frozen=True, slots=True)
class RobotState:
    """The latest state, as the UI needs it (radians, SI)."""

    t_monotonic_s: float
    cycle: int
    q_rad: Pair
    qd_rad_per_s: Pair
    tau_nm: Pair
    p_m: Pair
    force_n: Pair
    kp_nm_per_rad: Pair
    kd_nms_per_rad: Pair
    commanded_k_n_per_m: tuple[Pair, Pair] | None
    mode: ControlMode
    ramp_progress: float
    armed: bool
    calibrated: bool
    lease_held: bool
    alarms: tuple[RobotAlarm, ...]
    simulated: bool
    loop_rate_hz: float
    loop_overruns: int
    loop_cycles: int
    exercise: ExerciseStatus | None = None
    """The running exercise (the control process's own status value), or None."""
    device_estop: DeviceEStopState = DeviceEStopState.NOT_CONFIGURED
    """The e-stop button on the robot (none configured, released, pressed or unreadable)."""
    stale: bool = False
    """The last state of a control process that has ended: nothing is commanding the motors
    (``armed`` and ``lease_held`` are then False whatever the process last said)."""


@dataclass(frozen=True, slots=True)
class RobotEvent:
    """One event of the control process's event log (``message`` is for people).

    Attributes:
        command_id: the command this event answers (see :class:`RobotPort`), or None.
        refusal: why the command was refused (``COMMAND_REJECTED``).
        exercise: what happened to the exercise (``EXERCISE``).
    """

    seq: int
    t_monotonic_s: float
    kind: EventKind
    message: str
    fault: FaultCode | None = None
    command_id: CommandId | None = None
    refusal: Refusal | None = None
    exercise: ExercisePhase | None = None

    def answers(self, command_id: CommandId) -> bool:
        """Whether this event answers the command ``command_id``."""
        return self.command_id is not None and self.command_id == command_id


class RobotPort(Protocol):
    """What the service may ask of the robot. Every command carries the session's lease token
    and returns its id (the events answering it carry the id: :meth:`RobotEvent.answers`).

    Commands raise :class:`RobotUnavailableError` when there is no running control process.
    """

    @property
    def available(self) -> bool: ...

    @property
    def simulated(self) -> bool: ...

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def heartbeat(self, token: str) -> CommandId: ...

    def confirm_calibration(self, token: str) -> CommandId: ...

    def set_limits(self, token: str, limits: RobotLimits) -> CommandId: ...

    def arm(self, token: str) -> CommandId: ...

    def hold(self, token: str) -> CommandId: ...

    def disarm(self, token: str) -> CommandId: ...

    def release(self, token: str) -> CommandId: ...

    def set_prescription(self, token: str, prescription: RobotPrescription) -> CommandId: ...

    def estop(self, token: str, source: str) -> CommandId: ...

    def recover(self, token: str) -> CommandId: ...

    def set_external_force(self, token: str, f_on_arm_n: Pair) -> CommandId: ...

    def start_exercise(
        self, token: str, spec: ExerciseSpec, virtual_patient: VirtualPatientParams | None
    ) -> CommandId:
        """Run ``spec`` on the active stiffness prescription (``virtual_patient``: simulated
        arm only). The control process answers with an EXERCISE event or a rejection."""
        ...

    def stop_exercise(self, token: str) -> CommandId:
        """End the running exercise (the arm holds where it is)."""
        ...

    def latest(self) -> RobotState | None: ...

    def drain_events(self) -> list[RobotEvent]: ...

    def drain_blackbox(self) -> list[NDArray[np.void]]: ...

    def versions(self) -> dict[str, str]: ...

    def estop_flag(self) -> Any:
        """The control processes' shared e-stop flag for the e-stop gate (None: no control
        process in this installation, or a test double)."""
        ...

    def link(self) -> RobotLink:
        """The link to the control process now (health, live stream)."""
        ...

    def watch_link(self, listener: Callable[[RobotLink], None]) -> None:
        """Call ``listener`` (in the supervision thread, at once) each time the control
        process ends unexpectedly."""
        ...


class DisabledRobot:
    """No arm in this installation."""

    available = False
    simulated = False

    def start(self) -> None:
        _log.warning("robot disabled (REHAB_ROBOT=disabled): session control answers 503")

    def stop(self) -> None:
        return None

    def _no(self, *_args: object) -> NoReturn:
        raise RobotUnavailableError("the robot is disabled in this installation")

    heartbeat = confirm_calibration = arm = hold = disarm = recover = stop_exercise = _no
    set_limits = set_prescription = estop = set_external_force = start_exercise = release = _no

    def latest(self) -> RobotState | None:
        return None

    def drain_events(self) -> list[RobotEvent]:
        return []

    def drain_blackbox(self) -> list[NDArray[np.void]]:
        return []

    def versions(self) -> dict[str, str]:
        return {"robot": "disabled"}

    def link(self) -> RobotLink:
        return RobotLink(LinkState.DISABLED)

    def estop_flag(self) -> Any:
        return None

    def watch_link(self, listener: Callable[[RobotLink], None]) -> None:
        return None


class ControlRobot:
    """The control process (spawned) through ``backend.control.ControlClient``, supervised
    (:class:`~backend.app.control_watch.ControlWatch`).

    While the process is down, :meth:`latest` gives its last state marked ``stale`` (not
    armed, no lease) with the alarm ``CONTROL_PROCESS_LOST`` added; the alarm stays latched
    on the new process's state until the session that holds it acknowledges its alarms
    (:meth:`recover`), like any fault. Commands raise :class:`RobotUnavailableError` with the
    link's reason.
    """

    def __init__(self, settings: Settings) -> None:
        from backend.app.control_watch import ControlWatch, RestartBackoff

        self._config = _control_config(settings)
        self._watch = ControlWatch(
            self._config,
            RestartBackoff(
                first_delay_s=settings.control_restart_delay_s,
                max_delay_s=max(
                    settings.control_restart_delay_max_s, settings.control_restart_delay_s
                ),
                stable_s=settings.control_stable_s,
            ),
        )
        self._watch.listen(self._latch_lost)
        self.simulated = settings.robot is RobotMode.SIM
        self._started = False
        self._lost_alarm: RobotAlarm | None = None
        self._stale: RobotState | None = None

    @property
    def _client(self) -> ControlClient:
        """The current client (a dead one until the watch has started its successor)."""
        return self._watch.client

    @property
    def available(self) -> bool:
        return self._started and self._watch.link().up and self._client.alive

    def link(self) -> RobotLink:
        if not self._started:
            return RobotLink(LinkState.STOPPED)
        return self._watch.link()

    def estop_flag(self) -> Any:
        return self._watch.estop_flag

    def watch_link(self, listener: Callable[[RobotLink], None]) -> None:
        self._watch.listen(listener)

    def _latch_lost(self, link: RobotLink) -> None:
        self._stale = None  # seen again, with the alarm
        self._lost_alarm = RobotAlarm(
            FaultCode.CONTROL_PROCESS_LOST,
            f"the control process {link.cause}; a new one was started (zero gains, motors "
            "disarmed, calibration not confirmed): calibrate again",
        )

    def _unavailable(self) -> RobotUnavailableError:
        link = self.link()
        if link.up:  # ended a moment ago: the watch has not seen it yet
            return RobotUnavailableError("the control process is not running")
        return RobotUnavailableError(link.reason(time.monotonic()))

    def start(self) -> None:
        t0 = time.monotonic()
        self._watch.start()
        self._started = True
        _log.info(
            "control process started (%s arm) in %.1f s",
            "simulated" if self.simulated else "CAN",
            time.monotonic() - t0,
        )

    def stop(self) -> None:
        if self._started:
            self._started = False
            self._watch.stop()
            _log.info("control process stopped")

    def _send(self, command: Command) -> CommandId:
        from backend.control import ControlProcessError

        if not self.available:
            raise self._unavailable()
        try:
            self._client.send(command)
        except ControlProcessError as exc:
            raise RobotUnavailableError(str(exc)) from exc
        return command.command_id

    def heartbeat(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.Heartbeat(session_token=token))

    def confirm_calibration(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.ConfirmCalibration(session_token=token))

    def set_limits(self, token: str, limits: RobotLimits) -> CommandId:
        from backend.control import PatientLimits
        from backend.control import messages as m

        return self._send(
            m.SetLimits(
                session_token=token,
                limits=PatientLimits(
                    force_max_n=limits.force_max_n,
                    q_min_rad=limits.q_min_rad,
                    q_max_rad=limits.q_max_rad,
                ),
            )
        )

    def arm(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.Arm(session_token=token))

    def hold(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.Hold(session_token=token))

    def disarm(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.Disarm(session_token=token))

    def release(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.ReleaseLease(session_token=token))

    def set_prescription(self, token: str, prescription: RobotPrescription) -> CommandId:
        from backend.control import Prescription
        from backend.control import messages as m
        from backend.stiffness import Method

        p = prescription
        return self._send(
            m.SetPrescription(
                session_token=token,
                prescription=Prescription(
                    q0_rad=p.q0_rad,
                    k_n_per_m=p.k_n_per_m,
                    method=Method(p.method),
                    kp_nm_per_rad=p.kp_nm_per_rad,
                    kd_nms_per_rad=p.kd_nms_per_rad,
                    d_m=p.d_m,
                ),
            )
        )

    def estop(self, token: str, source: str) -> CommandId:
        from backend.control import messages as m

        if not self.available:
            raise RobotUnavailableError(self._estop_words())
        return self._send(m.EStop(session_token=token, source=source))

    def _estop_words(self) -> str:
        """What is true when the e-stop cannot be sent because no control process runs."""
        reason = str(self._unavailable())
        if self.simulated:
            return (
                f"Nothing to stop: {reason}. The simulated arm stopped with the control "
                "process, and a new control process starts with zero gains and never arms by "
                "itself."
            )
        return (
            f"The e-stop could not be sent: {reason}. No command reaches the motors now: they "
            "go limp after their firmware's CAN timeout (set at commissioning), and a new "
            "control process starts with zero gains and never arms by itself. If the arm still "
            "moves, use the hardware e-stop."
        )

    def recover(self, token: str) -> CommandId:
        from backend.control import messages as m

        cid = self._send(m.Recover(session_token=token))
        # The service's own alarm is acknowledged with the control process's (the session
        # machine sends this only for the session that holds the lease).
        self._lost_alarm = None
        return cid

    def set_external_force(self, token: str, f_on_arm_n: Pair) -> CommandId:
        from backend.control import messages as m

        if not self.simulated:
            raise RobotUnavailableError(
                "an external force can only be simulated on the simulated arm"
            )
        return self._send(m.SetExternalForce(session_token=token, f_on_arm_n=f_on_arm_n))

    def start_exercise(
        self, token: str, spec: ExerciseSpec, virtual_patient: VirtualPatientParams | None
    ) -> CommandId:
        from backend.control import messages as m

        if virtual_patient is not None and not self.simulated:
            raise RobotUnavailableError("a virtual patient can only run on the simulated arm")
        return self._send(
            m.StartExercise(session_token=token, spec=spec, virtual_patient=virtual_patient)
        )

    def stop_exercise(self, token: str) -> CommandId:
        from backend.control import messages as m

        return self._send(m.StopExercise(session_token=token))

    def latest(self) -> RobotState | None:
        if not self._started:
            return None
        up = self._watch.link().up
        if not up and self._stale is not None:
            return self._stale  # the dead process's last state, as first seen stale
        client = self._client
        s = client.latest_state()
        if s is None:
            return None
        st = self._state(s)
        if self._lost_alarm is not None:
            st = replace(st, alarms=(*st.alarms, self._lost_alarm))
        if not up or not client.alive:
            # nothing commands the motors: no "armed" and no lease from a dead process
            st = replace(st, stale=True, armed=False, lease_held=False)
            self._stale = st
        else:
            self._stale = None
        return st

    def _state(self, s: Any) -> RobotState:
        p = s.prescription
        return RobotState(
            t_monotonic_s=s.t_monotonic_s,
            cycle=s.cycle,
            q_rad=_pair(s.q_rad),
            qd_rad_per_s=_pair(s.qd_rad_per_s),
            tau_nm=_pair(s.tau_nm),
            p_m=_pair(s.p_m),
            force_n=_pair(s.force_n),
            kp_nm_per_rad=_pair(s.command.kp_nm_per_rad),
            kd_nms_per_rad=_pair(s.command.kd_nms_per_rad),
            commanded_k_n_per_m=None
            if p is None
            else (_pair(p.k_n_per_m[0]), _pair(p.k_n_per_m[1])),
            mode=ControlMode(s.mode),
            ramp_progress=float(s.ramp_progress),
            armed=bool(s.armed),
            calibrated=bool(s.calibrated),
            lease_held=bool(s.lease_held),
            alarms=tuple(RobotAlarm(f.code, f.message) for f in s.latched_faults),
            simulated=bool(s.simulated),
            loop_rate_hz=float(s.stats.rate_hz),
            loop_overruns=int(s.stats.overruns),
            loop_cycles=int(s.stats.cycles),
            exercise=s.exercise,
            device_estop=DeviceEStopState(s.device_estop),
        )

    def drain_events(self) -> list[RobotEvent]:
        if not self._started:
            return []
        return [
            RobotEvent(
                seq=e.seq,
                t_monotonic_s=e.t_monotonic_s,
                kind=e.kind,
                message=e.message,
                fault=e.fault,
                command_id=e.command_id,
                refusal=e.refusal,
                exercise=e.exercise,
            )
            for e in self._client.drain_events()
        ]

    def drain_blackbox(self) -> list[NDArray[np.void]]:
        if not self._started:
            return []
        return list(self._client.drain_blackbox())

    def versions(self) -> dict[str, str]:
        cfg = self._config
        return {
            "robot": "simulated" if self.simulated else "can",
            "loop_rate_hz": f"{cfg.loop.rate_hz:g}",
            "firmware": "AK70-10 firmware twin" if self.simulated else "AK70-10 (MIT mode)",
            "safe_state": str(cfg.supervisor.safe_state),
            "device_estop": "none"
            if cfg.device_estop is None
            else f"GPIO {cfg.device_estop.pin_bcm}, {cfg.device_estop.wiring}, "
            f"{'internal' if cfg.device_estop.internal_pull else 'external'} pull, "
            f"release debounce {cfg.device_estop.debounce_s:g} s",
        }


def _pair(v: Any) -> Pair:
    a, b = (float(x) for x in v)
    return (a if math.isfinite(a) else 0.0, b if math.isfinite(b) else 0.0)


def make_robot(settings: Settings) -> RobotPort:
    """The robot these settings ask for (not started)."""
    if settings.robot is RobotMode.DISABLED:
        return DisabledRobot()
    return ControlRobot(settings)
