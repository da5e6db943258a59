"""Run a validation protocol on a rig (layer: backend validation, experiment runner).

:func:`run_protocol` is the API (the CLI, and later the service's REST route, call it)::

    result = run_protocol(TABLE_I, SimRig(sim_rig_config(SimPreset.IDEAL)), run_dir=Path("runs/a"))

For each test of the protocol (Table I order): map the prescription with the protocol's method
(:func:`backend.stiffness.map_stiffness`; an infeasible one is recorded, not run), mount the
rig at the pose, enable the motors, tare the F/T sensor with zero gains, ramp the gains in
(:class:`backend.control.controllers.ModeManager`: the same ``KpController`` /
``HybridController`` the control process runs, so ``hybrid`` gets its host-side feed-forward
every control cycle), then visit the stops: move the carriage, keep cycling while it moves and
for ``settle_s``, then average the force over ``sample_s``. At the end of a test, and on any
fault, cancellation or exception, the arm goes to the safe state (zero gains and feed-forward,
motor mode exited) and the carriage stops.

Cancelling (``cancel()`` returning true, or Ctrl-C) keeps every completed test and the partial
one (status ``cancelled``); with a run folder, calling again resumes: completed tests are
skipped.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import enum
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.control.arm import ArmReading, JointCommand
from backend.control.config import ControllerConfig
from backend.control.controllers import ModeManager, Prescription
from backend.control.estimator import estimate_state
from backend.stiffness import MappingResult, Method, map_stiffness
from backend.stiffness.compensated import (
    CompensatedLaw,
    CompensatedMapping,
    CompensatedMethod,
    Transmission,
    map_compensated,
)
from backend.validation.analysis import TestAnalysis, analyse_test
from backend.validation.protocol import Stop, TestSpec, ValidationProtocol
from backend.validation.rig import Rig
from backend.validation.store import RAW_COLUMNS, RunStore

__all__ = [
    "Progress",
    "RunResult",
    "RunStatus",
    "TestResult",
    "TestStatus",
    "run_protocol",
]

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Zero-gain cycles averaged for the sensor tare, and the pause before it, s.
_TARE_S = 0.02
_SETTLE_BEFORE_TARE_S = 0.01
#: The carriage's status is polled at most this often (a serial round trip on the real rig), s.
_ACTUATOR_POLL_S = 0.02
#: While cooling down, the motors are asked for their temperature this often, s; at most this long.
_COOLDOWN_POLL_S = 0.5
_COOLDOWN_MAX_S = 3600.0


class TestStatus(enum.StrEnum):
    """How a test ended."""

    __test__ = False

    COMPLETE = "complete"
    CANCELLED = "cancelled"
    FAULT = "fault"
    INFEASIBLE = "infeasible"


class RunStatus(enum.StrEnum):
    """How a run ended."""

    COMPLETE = "complete"
    CANCELLED = "cancelled"
    INCOMPLETE = "incomplete"  # some tests faulted or were infeasible


@dataclass(frozen=True, slots=True)
class Progress:
    """A progress report, sent after every stop.

    Attributes:
        test: the running test.
        test_position: 1-based position of the test among those run now.
        tests_to_run: how many tests run now (completed ones of a resumed run excluded).
        stops_done / stops_total: stops finished / planned, over the tests run now.
        rig_time_s: the rig's clock since the run started (simulated on the simulated rig), s.
        wall_time_s: wall time since the run started, s.
    """

    test: TestSpec
    test_position: int
    tests_to_run: int
    stops_done: int
    stops_total: int
    rig_time_s: float
    wall_time_s: float


@dataclass(frozen=True, slots=True)
class TestResult:
    """One test's outcome (also what its JSON file holds).

    Attributes:
        spec: the test.
        status: how it ended; ``message`` says why if not complete.
        mapping: the mapper's prescription and exact-kinematics prediction.
        stop_s_m / stop_branch / stop_cycle: the stops visited, shape (n,).
        stop_force_n: force the rig applies on the arm along the axis, averaged over each
            stop's window, (n,), N; ``stop_force_std_n`` its standard deviation in the window.
        analysis: the force-displacement analysis (complete tests only).
        rig_time_s / wall_time_s: the test's duration on the rig's clock and on the wall, s.
    """

    __test__ = False

    spec: TestSpec
    status: TestStatus
    message: str
    mapping: dict[str, Any]
    stop_s_m: FloatArray
    stop_branch: NDArray[np.str_]
    stop_cycle: NDArray[np.int64]
    stop_force_n: FloatArray
    stop_force_std_n: FloatArray
    analysis: TestAnalysis | None
    rig_time_s: float
    wall_time_s: float

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data."""
        return {
            "spec": self.spec.to_json(),
            "status": self.status.value,
            "message": self.message,
            "mapping": self.mapping,
            "stops": {
                "s_m": self.stop_s_m.tolist(),
                "branch": self.stop_branch.tolist(),
                "cycle": self.stop_cycle.tolist(),
                "force_n": self.stop_force_n.tolist(),
                "force_std_n": self.stop_force_std_n.tolist(),
            },
            "analysis": None if self.analysis is None else self.analysis.to_json(),
            "rig_time_s": self.rig_time_s,
            "wall_time_s": self.wall_time_s,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TestResult:
        """Inverse of :meth:`to_json` (the analysis is recomputed from the stops)."""
        st = data["stops"]
        s = np.asarray(st["s_m"], dtype=np.float64)
        branch = np.asarray(st["branch"], dtype=np.str_)
        force = np.asarray([math.nan if v is None else v for v in st["force_n"]], dtype=float)
        status = TestStatus(data["status"])
        analysis = analyse_test(s, force, branch) if status is TestStatus.COMPLETE else None
        return cls(
            spec=TestSpec.from_json(data["spec"]),
            status=status,
            message=str(data.get("message", "")),
            mapping=dict(data["mapping"]),
            stop_s_m=s,
            stop_branch=branch,
            stop_cycle=np.asarray(st["cycle"], dtype=np.int64),
            stop_force_n=force,
            stop_force_std_n=np.asarray(
                [math.nan if v is None else v for v in st["force_std_n"]], dtype=float
            ),
            analysis=analysis,
            rig_time_s=float(data.get("rig_time_s") or 0.0),
            wall_time_s=float(data.get("wall_time_s") or 0.0),
        )


@dataclass(frozen=True, slots=True)
class RunResult:
    """A run's outcome.

    Attributes:
        status: complete, cancelled, or incomplete (a test faulted or was infeasible).
        tests: every test of the protocol that has a result (loaded ones included), in order.
        run_dir: the run folder, if any.
        rig_time_s / wall_time_s: this call's duration on the rig's clock / the wall, s.
        skipped: IDs of tests skipped because a previous call completed them.
    """

    status: RunStatus
    tests: list[TestResult]
    run_dir: Path | None
    rig_time_s: float
    wall_time_s: float
    skipped: tuple[str, ...]


Feedforward = Callable[[ArmReading], tuple[float, float]]
"""A host-side torque added to the prescription's command every cycle, from the latest
reading (weighted by the ramp), N·m per joint."""


@dataclass(frozen=True, slots=True)
class _Plan:
    """What one test runs: the mapping's record, and the law (None when infeasible)."""

    mapping_json: dict[str, Any]
    violations: list[str]
    prescription: Prescription
    feedforward: Feedforward | None


class _CancelledError(Exception):
    pass


class _AbortError(Exception):
    pass


def _mapping_json(m: MappingResult) -> dict[str, Any]:
    p = m.profile
    return {
        "method": m.method.value,
        "k_theta_nm_per_rad": m.k_theta_nm_per_rad.tolist(),
        "kd_nms_per_rad": m.kd_nms_per_rad.tolist(),
        "d_m": m.d_m.tolist(),
        "k_target_n_per_m": m.k_target_n_per_m.tolist(),
        "feasible": m.feasible,
        "violations": [str(v) for v in m.violations],
        "worst_error": m.worst_error,
        "profile": {
            "s_m": p.s_m.tolist(),
            "force_along_n": p.force_along_n.tolist(),
            "k_plus_n_per_m": p.k_plus_n_per_m,
            "k_minus_n_per_m": p.k_minus_n_per_m,
            "k_designated_n_per_m": p.k_designated_n_per_m,
        },
    }


def _compensated_json(m: CompensatedMapping) -> dict[str, Any]:
    rigid = _mapping_json(m.rigid)
    tr = m.transmission
    return {
        **rigid,
        "method": CompensatedMethod.COMPENSATED.value,
        "k_theta_nm_per_rad": m.kp_nm_per_rad.tolist(),
        "kd_nms_per_rad": m.kd_nms_per_rad.tolist(),
        "link_k_theta_nm_per_rad": rigid["k_theta_nm_per_rad"],
        "feasible": m.feasible,
        "violations": [str(v) for v in m.violations],
        "transmission": [
            {
                "compliance_rad_per_nm": j.compliance_rad_per_nm,
                "backlash_rad": j.backlash_rad,
                "coulomb_nm": j.coulomb_nm,
                "viscous_nm_s_per_rad": j.viscous_nm_s_per_rad,
            }
            for j in tr.joints
        ],
    }


def _pair(a: Any) -> tuple[float, float]:
    return (float(a[0]), float(a[1]))


def _plan(
    rig: Rig,
    protocol: ValidationProtocol,
    spec: TestSpec,
    transmission: Transmission | None,
) -> _Plan:
    """Map one test with the protocol's method."""
    k = spec.k_matrix_n_per_m()
    d = protocol.displacement_vector_m(spec)
    k_rows = (_pair(k[0]), _pair(k[1]))
    if protocol.method is CompensatedMethod.COMPENSATED:
        if transmission is None:
            raise ValueError(
                "the compensated method needs the rig's identified transmission "
                "(run the identification first)"
            )
        cm = map_compensated(
            rig.geometry, spec.q0_rad, k, d, transmission, path_s_m=protocol.path_s_m()
        )
        kp = np.where(np.isfinite(cm.kp_nm_per_rad), cm.kp_nm_per_rad, 0.0)
        law = CompensatedLaw(rig.geometry, k, spec.q0_rad, kp, transmission)

        def feedforward(reading: ArmReading) -> tuple[float, float]:
            return law(reading.q_rad, reading.qd_rad_per_s)

        prescription = Prescription(
            q0_rad=spec.q0_rad,
            k_n_per_m=k_rows,
            method=Method.PAPER,  # the control process's Kp mode; the law adds the rest
            kp_nm_per_rad=_pair(kp),
            kd_nms_per_rad=_pair(cm.kd_nms_per_rad),
            d_m=_pair(cm.rigid.d_m),
        )
        return _Plan(
            _compensated_json(cm),
            [str(v) for v in cm.violations],
            prescription,
            feedforward,
        )
    mapping = map_stiffness(
        rig.geometry, spec.q0_rad, k, d, protocol.method, path_s_m=protocol.path_s_m()
    )
    prescription = Prescription(
        q0_rad=spec.q0_rad,
        k_n_per_m=k_rows,
        method=mapping.method,
        kp_nm_per_rad=_pair(mapping.k_theta_nm_per_rad),
        kd_nms_per_rad=_pair(mapping.kd_nms_per_rad),
        d_m=_pair(mapping.d_m),
    )
    return _Plan(_mapping_json(mapping), [str(v) for v in mapping.violations], prescription, None)


class _Loop:
    """The control loop of one test: one exchange per period, checks, cancellation."""

    def __init__(
        self,
        rig: Rig,
        protocol: ValidationProtocol,
        spec: TestSpec,
        cancel: Callable[[], bool],
        feedforward: Feedforward | None = None,
    ) -> None:
        self.rig = rig
        self.feedforward = feedforward
        self.period_s = protocol.control_period_s
        self.force_limit_n = protocol.force_limit_n
        self.u = spec.direction
        self.modes = ModeManager(rig.geometry, ControllerConfig(ramp_s=protocol.ramp_s))
        self.cancel = cancel
        self.reading: ArmReading | None = None
        self.last_command = JointCommand.zero()
        self.bias_n: tuple[float, float] = (0.0, 0.0)
        self._moving = False
        self._next_poll_s = -math.inf

    def rig_force_n(self) -> tuple[float, float]:
        """Force the rig applies on the arm, base frame, tared, N (minus the sensor's)."""
        fx, fy = self.rig.sensor.planar_force_on_sensor_base_n()
        return (-(fx - self.bias_n[0]), -(fy - self.bias_n[1]))

    def cycle(self) -> ArmReading:
        if self.cancel():
            raise _CancelledError("cancelled")
        now = self.rig.now_s()
        if self.reading is None:
            raise _AbortError("the loop has no reading yet (enable first)")
        state = estimate_state(self.rig.geometry, self.reading)
        command = self.modes.command(state, now)
        if self.feedforward is not None:
            # the ramp blends from the zero command: its weight scales the whole law
            s = self.modes.ramp_progress
            ff = self.feedforward(self.reading)
            tau = command.tau_ff_nm
            command = dataclasses.replace(
                command, tau_ff_nm=(tau[0] + s * ff[0], tau[1] + s * ff[1])
            )
        self.last_command = command
        reading = self.rig.arm.cycle(command)
        if reading.faults:
            raise _AbortError("; ".join(f.message for f in reading.faults))
        self.reading = reading
        self.rig.wait_next_cycle(self.period_s)
        return reading

    def run_for(self, duration_s: float) -> None:
        for _ in range(max(0, round(duration_s / self.period_s))):
            self.cycle()

    def carriage_moving(self) -> bool:
        now = self.rig.now_s()
        if now >= self._next_poll_s:
            self._moving = self.rig.actuator.moving
            self._next_poll_s = now + _ACTUATOR_POLL_S
        return self._moving

    def check_force(self, f: tuple[float, float]) -> None:
        if math.hypot(*f) > self.force_limit_n:
            raise _AbortError(
                f"interaction force {math.hypot(*f):.1f} N above the protocol's limit "
                f"{self.force_limit_n:.1f} N"
            )


def _run_test(  # noqa: C901 - one linear test sequence; its safety path kept in one place
    rig: Rig,
    protocol: ValidationProtocol,
    spec: TestSpec,
    plan: _Plan,
    cancel: Callable[[], bool],
    on_stop: Callable[[], None],
) -> tuple[TestStatus, str, list[tuple[Stop, float, float]], FloatArray]:
    """Run one test; always leaves the arm in the safe state. Returns the status, a message,
    the (stop, mean force, std) of every finished stop and the raw samples."""
    loop = _Loop(rig, protocol, spec, cancel, plan.feedforward)
    done: list[tuple[Stop, float, float]] = []
    rows: list[list[float]] = []
    status, message = TestStatus.COMPLETE, ""
    u = spec.direction
    try:
        _cool_down(rig, protocol, cancel)
        rig.prepare(spec.q0_rad, u)
        rig.actuator.set_speed(protocol.carriage_speed_m_per_s)
        reading = rig.arm.enable()
        if reading.faults:
            raise _AbortError("enable failed: " + "; ".join(f.message for f in reading.faults))
        loop.reading = reading
        loop.run_for(_SETTLE_BEFORE_TARE_S)
        tare = []
        for _ in range(max(1, round(_TARE_S / loop.period_s))):
            loop.cycle()
            tare.append(rig.sensor.planar_force_on_sensor_base_n())
        loop.bias_n = (float(np.mean([t[0] for t in tare])), float(np.mean([t[1] for t in tare])))
        loop.modes.set_prescription(plan.prescription, rig.now_s())
        loop.run_for(protocol.ramp_s + protocol.settle_s)
        n_sample = max(1, round(protocol.sample_s / loop.period_s))
        for stop in protocol.stops():
            rig.actuator.move_to(stop.s_m)
            expected = abs(stop.s_m - rig.actuator.position_m) / protocol.carriage_speed_m_per_s
            deadline = rig.now_s() + 3.0 * expected + 1.0
            loop._next_poll_s = -math.inf
            while loop.carriage_moving():
                loop.cycle()
                loop.check_force(loop.rig_force_n())
                if rig.now_s() > deadline:
                    raise _AbortError(f"the carriage did not reach {stop.s_m * 1e3:.1f} mm")
            loop.run_for(protocol.settle_s)
            forces = []
            for _ in range(n_sample):
                r = loop.cycle()
                f = loop.rig_force_n()
                loop.check_force(f)
                along = f[0] * u[0] + f[1] * u[1]
                forces.append(along)
                rows.append(
                    [
                        rig.now_s(),
                        stop.index,
                        rig.actuator.position_m,
                        f[0],
                        f[1],
                        along,
                        *r.q_rad,
                        *r.tau_nm,
                    ]
                )
            done.append((stop, float(np.mean(forces)), float(np.std(forces))))
            on_stop()
        rig.actuator.move_to(0.0)
    except _CancelledError:
        status, message = TestStatus.CANCELLED, "cancelled by the operator"
    except KeyboardInterrupt:
        status, message = TestStatus.CANCELLED, "interrupted (Ctrl-C)"
    except _AbortError as exc:
        status, message = TestStatus.FAULT, str(exc)
    except Exception as exc:  # noqa: BLE001 - any test failure ends as FAULT, rig made safe
        _log.exception("test %s failed", spec.test_id)
        status, message = TestStatus.FAULT, f"{type(exc).__name__}: {exc}"
    finally:
        _safe(rig)
    samples = np.asarray(rows, dtype=np.float64).reshape(-1, len(RAW_COLUMNS))
    return status, message, done, samples


def _hottest_c(reading: ArmReading) -> float:
    temps = [t for t in reading.temperature_c if t is not None]
    return max(temps, default=-math.inf)


def _cool_down(rig: Rig, protocol: ValidationProtocol, cancel: Callable[[], bool]) -> None:
    """Wait in the safe state (zero commands) until the motors are cool enough to start."""
    reading = rig.arm.cycle(JointCommand.zero())
    if _hottest_c(reading) < protocol.cooldown_above_c:
        return
    t0 = rig.now_s()
    _log.warning(
        "motors at %.0f °C: cooling down to %.0f °C", _hottest_c(reading), protocol.cooldown_to_c
    )
    while _hottest_c(reading) > protocol.cooldown_to_c:
        if cancel():
            raise _CancelledError("cancelled")
        if rig.now_s() - t0 > _COOLDOWN_MAX_S:
            raise _AbortError(f"the motors did not cool down within {_COOLDOWN_MAX_S:.0f} s")
        rig.wait_next_cycle(_COOLDOWN_POLL_S)
        reading = rig.arm.cycle(JointCommand.zero())
    _log.info("cooled down in %.0f s", rig.now_s() - t0)


def _safe(rig: Rig) -> None:
    """The safe state: zero gains and feed-forward, motor mode off; stop the carriage."""
    try:
        rig.arm.safe_state()
    except Exception:  # noqa: BLE001 - safe_state never raises by contract; log if an arm breaks it
        _log.exception("safe_state raised")
    try:
        rig.actuator.stop()
    except Exception:  # noqa: BLE001 - safe path: log and go on
        _log.exception("stopping the carriage failed")


def _result(
    spec: TestSpec,
    status: TestStatus,
    message: str,
    mapping: dict[str, Any],
    done: list[tuple[Stop, float, float]],
    rig_time_s: float,
    wall_time_s: float,
) -> TestResult:
    s = np.array([d[0].s_m for d in done], dtype=np.float64)
    branch = np.array([d[0].branch for d in done], dtype=np.str_)
    force = np.array([d[1] for d in done], dtype=np.float64)
    analysis = analyse_test(s, force, branch) if status is TestStatus.COMPLETE else None
    return TestResult(
        spec=spec,
        status=status,
        message=message,
        mapping=mapping,
        stop_s_m=s,
        stop_branch=branch,
        stop_cycle=np.array([d[0].cycle for d in done], dtype=np.int64),
        stop_force_n=force,
        stop_force_std_n=np.array([d[2] for d in done], dtype=np.float64),
        analysis=analysis,
        rig_time_s=rig_time_s,
        wall_time_s=wall_time_s,
    )


def run_protocol(  # noqa: C901 - one linear protocol loop; its safety path kept in one place
    protocol: ValidationProtocol,
    rig: Rig,
    *,
    run_dir: Path | None = None,
    progress: Callable[[Progress], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    metadata: Mapping[str, Any] | None = None,
    only: Callable[[TestSpec], bool] | None = None,
    transmission: Transmission | None = None,
) -> RunResult:
    """Run ``protocol`` on ``rig`` (see the module docstring).

    Args:
        protocol: what to run.
        rig: the simulated or real rig (not closed here).
        run_dir: the run folder; completed tests found there are skipped (resume). ``None``:
            keep results in memory only.
        progress: called after every stop (and once per skipped test is not reported).
        cancel: polled every control cycle; true → safe state, stop, keep partial results.
        metadata: extra run metadata (software version, operator, ...), stored in run.json.
        only: run only the tests for which it returns true (others are left as they are).
        transmission: the rig's identified transmission (``compensated`` needs it; see
            :mod:`backend.validation.identification`).

    Returns:
        The run's result; Ctrl-C during a test is turned into a ``cancelled`` result.

    Raises:
        ValueError: ``run_dir`` holds a run of another protocol, or ``compensated`` without a
            transmission.
    """
    if protocol.method is CompensatedMethod.COMPENSATED and transmission is None:
        raise ValueError(
            "the compensated method needs the rig's identified transmission "
            "(run the identification first)"
        )
    cancel_fn = cancel or (lambda: False)
    store = RunStore(run_dir) if run_dir is not None else None
    now_iso = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    run_meta: dict[str, Any]
    if store is not None and store.exists():
        run_meta = store.read_run()
        if run_meta["protocol"] != _roundtrip(protocol.to_json()):
            raise ValueError(f"{run_dir} holds a run of another protocol; use a new folder")
        run_meta.setdefault("resumed", []).append(now_iso)
    else:
        run_meta = {
            "format": 1,
            "created": now_iso,
            "protocol": protocol.to_json(),
            "rig": rig.metadata(),
            "geometry": dataclasses.asdict(rig.geometry),
            "software": dict(metadata or {}),
        }
    run_meta["status"] = "running"
    if store is not None:
        store.write_run(run_meta)
    completed = store.completed() if store is not None else set()
    specs = [t for t in protocol.tests() if only is None or only(t)]
    to_run = [t for t in specs if t.test_id not in completed]
    stops_per_test = len(protocol.stops())
    stops_total = stops_per_test * len(to_run)
    wall0, rig0 = time.perf_counter(), rig.now_s()
    stops_done = 0
    results: dict[str, TestResult] = {}
    cancelled = False
    for position, spec in enumerate(to_run, 1):
        plan = _plan(rig, protocol, spec, transmission)
        mapping_json = plan.mapping_json
        t_wall, t_rig = time.perf_counter(), rig.now_s()

        def on_stop(spec: TestSpec = spec, position: int = position) -> None:
            nonlocal stops_done
            stops_done += 1
            if progress is not None:
                progress(
                    Progress(
                        test=spec,
                        test_position=position,
                        tests_to_run=len(to_run),
                        stops_done=stops_done,
                        stops_total=stops_total,
                        rig_time_s=rig.now_s() - rig0,
                        wall_time_s=time.perf_counter() - wall0,
                    )
                )

        if plan.violations:
            status, message = TestStatus.INFEASIBLE, "; ".join(plan.violations)
            done: list[tuple[Stop, float, float]] = []
            samples = np.zeros((0, len(RAW_COLUMNS)))
            stops_done += stops_per_test
        else:
            _log.info("test %s: %s", spec.test_id, mapping_json["k_theta_nm_per_rad"])
            status, message, done, samples = _run_test(
                rig, protocol, spec, plan, cancel_fn, on_stop
            )
        result = _result(
            spec,
            status,
            message,
            mapping_json,
            done,
            rig.now_s() - t_rig,
            time.perf_counter() - t_wall,
        )
        results[spec.test_id] = result
        if store is not None:
            store.write_test(spec.test_id, result.to_json(), samples)
        if status is TestStatus.CANCELLED:
            cancelled = True
            break
    loaded = _load_completed(store, specs, results)
    ordered = [r for t in specs if (r := results.get(t.test_id) or loaded.get(t.test_id))]
    if cancelled:
        run_status = RunStatus.CANCELLED
    elif len(ordered) == len(specs) and all(r.status is TestStatus.COMPLETE for r in ordered):
        run_status = RunStatus.COMPLETE
    else:
        run_status = RunStatus.INCOMPLETE
    wall, rig_time = time.perf_counter() - wall0, rig.now_s() - rig0
    run_meta["status"] = run_status.value
    run_meta.setdefault("calls", []).append(
        {"started": now_iso, "wall_time_s": wall, "rig_time_s": rig_time, "tests": len(results)}
    )
    if store is not None:
        store.write_run(run_meta)
    return RunResult(
        status=run_status,
        tests=ordered,
        run_dir=run_dir,
        rig_time_s=rig_time,
        wall_time_s=wall,
        skipped=tuple(t.test_id for t in specs if t.test_id in completed),
    )


def _roundtrip(data: dict[str, Any]) -> Any:
    import json

    return json.loads(json.dumps(data))


def _load_completed(
    store: RunStore | None, specs: list[TestSpec], fresh: Mapping[str, TestResult]
) -> dict[str, TestResult]:
    out: dict[str, TestResult] = {}
    if store is None:
        return out
    for spec in specs:
        if spec.test_id in fresh:
            continue
        data = store.read_test(spec.test_id)
        if data is not None:
            out[spec.test_id] = TestResult.from_json(data)
    return out


def load_run(run_dir: Path) -> tuple[dict[str, Any], list[TestResult]]:
    """Read a run folder: its ``run.json`` and every test result in Table I order."""
    store = RunStore(run_dir)
    meta = store.read_run()
    protocol = ValidationProtocol.from_json(meta["protocol"])
    tests = []
    for spec in protocol.tests():
        data = store.read_test(spec.test_id)
        if data is not None:
            tests.append(TestResult.from_json(data))
    return meta, tests
