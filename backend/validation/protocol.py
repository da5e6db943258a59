"""The validation experiment's protocol, as data (layer: backend validation, pure).

The paper's Section IV / Table I, fixed in ``shared/design/STIFFNESS.md`` ("Validation
protocol"): two reference poses, (0°, 0°) and (30°, 30°); the X and the Y axis; designated
stiffness k = 500 … 3000 N/m on the tested axis (the other axis the same unless set); joint
stiffness mapped for a +30 mm displacement along the tested axis; the carriage moves the
endpoint −30 … +30 mm in 2 mm steps — from 0 out to +30, back to 0, out to −30, back to 0 —
three cycles, and the force along the axis is recorded at each stop (averaged over a short
window after the settling time) and averaged over the cycles. :data:`TABLE_I` is that protocol.

A :class:`ValidationProtocol` expands into :class:`TestSpec` values in Table I's order
(:meth:`ValidationProtocol.tests`): pose, then axis (X first), then stiffness. Both convert to
and from plain JSON data, so a run folder records exactly what was run.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.stiffness import Axis, Method, stiffness_matrix
from backend.stiffness.compensated import CompensatedMethod

__all__ = [
    "TABLE_I",
    "AnyMethod",
    "Branch",
    "Stop",
    "TestSpec",
    "ValidationProtocol",
    "parse_method",
]

FloatArray = NDArray[np.float64]
Pair = tuple[float, float]

AnyMethod = Method | CompensatedMethod
"""A method the experiment can run: the mapper's, or ``compensated`` (which also needs the
rig's identified transmission, see :mod:`backend.stiffness.compensated`)."""


def parse_method(name: str) -> AnyMethod:
    """``"paper"`` → ``Method.PAPER``, …, ``"compensated"`` → ``CompensatedMethod.COMPENSATED``.

    Raises:
        ValueError: not a method's name.
    """
    if name in CompensatedMethod.__members__.values():
        return CompensatedMethod(name)
    return Method(name)


#: Stop branches: ``out`` moves away from 0 (|s| grows, loading), ``back`` returns towards it.
Branch = str
OUT: Branch = "out"
BACK: Branch = "back"


@dataclass(frozen=True, slots=True)
class Stop:
    """One stop of the carriage.

    Attributes:
        index: position in the test's sequence of stops.
        cycle: 0-based cycle number.
        s_m: carriage position along the test axis, m.
        branch: ``"out"`` or ``"back"`` (the first stop, at 0, counts as ``"back"``).
    """

    index: int
    cycle: int
    s_m: float
    branch: Branch


@dataclass(frozen=True, slots=True)
class TestSpec:
    """One test: a pose, an axis and a designated stiffness (a row of Table I).

    Attributes:
        number: Table I's test number, 1-based.
        q0_rad: reference pose (theta1, theta2), rad.
        axis: tested axis.
        k_n_per_m: designated stiffness on the tested axis, N/m.
        k_other_n_per_m: stiffness on the other axis, N/m.
    """

    __test__ = False  # not a pytest test class

    number: int
    q0_rad: Pair
    axis: Axis
    k_n_per_m: float
    k_other_n_per_m: float

    @property
    def test_id(self) -> str:
        """A file-name-safe identifier, e.g. ``t07_q0-0_y_k500``."""
        d = [round(math.degrees(a)) for a in self.q0_rad]
        return f"t{self.number:02d}_q{d[0]}-{d[1]}_{self.axis.value}_k{self.k_n_per_m:g}"

    @property
    def direction(self) -> Pair:
        """Unit vector of the tested axis, base frame."""
        return (1.0, 0.0) if self.axis is Axis.X else (0.0, 1.0)

    @property
    def pose_label(self) -> str:
        """``"(0°, 0°)"``."""
        d = [math.degrees(a) for a in self.q0_rad]
        return f"({d[0]:g}°, {d[1]:g}°)"

    def k_matrix_n_per_m(self) -> FloatArray:
        """The target stiffness K, 2x2, N/m (no cross term)."""
        if self.axis is Axis.X:
            return stiffness_matrix(self.k_n_per_m, self.k_other_n_per_m)
        return stiffness_matrix(self.k_other_n_per_m, self.k_n_per_m)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data."""
        return {
            "number": self.number,
            "test_id": self.test_id,
            "q0_rad": list(self.q0_rad),
            "q0_deg": [math.degrees(a) for a in self.q0_rad],
            "axis": self.axis.value,
            "k_n_per_m": self.k_n_per_m,
            "k_other_n_per_m": self.k_other_n_per_m,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TestSpec:
        """Inverse of :meth:`to_json`."""
        q = data["q0_rad"]
        return cls(
            number=int(data["number"]),
            q0_rad=(float(q[0]), float(q[1])),
            axis=Axis(data["axis"]),
            k_n_per_m=float(data["k_n_per_m"]),
            k_other_n_per_m=float(data["k_other_n_per_m"]),
        )


@dataclass(frozen=True, slots=True)
class ValidationProtocol:
    """The whole experiment (SI; degrees only in labels).

    Attributes:
        name: a label.
        poses_rad: reference poses (theta1, theta2), rad.
        axes: tested axes, in order.
        stiffnesses_n_per_m: designated stiffnesses on the tested axis, N/m.
        other_axis_stiffness_n_per_m: stiffness of the non-tested axis, N/m; ``None``: the same
            as the tested axis (Table I).
        predicted_displacement_m: the displacement the joint stiffness is mapped for, along
            the tested axis (signed), m.
        range_m: the carriage goes from −range to +range, m.
        step_m: distance between stops, m.
        cycles: number of out-and-back cycles.
        settle_s: wait after the carriage stops before sampling, s.
        sample_s: averaging window at each stop, s.
        carriage_speed_m_per_s: carriage speed between stops, m/s.
        method: the mapping method (``compensated`` needs the identified transmission).
        control_period_s: the arm's control period (2 ms = 500 Hz), s.
        ramp_s: gain ramp from the zero command into the prescription, s.
        force_limit_n: abort the test (safe state) above this interaction force, N.
        cooldown_above_c: before a test, if a motor reports this temperature or more, wait in
            the safe state until both report ``cooldown_to_c`` or less, °C.
        cooldown_to_c: see ``cooldown_above_c``, °C.
    """

    name: str = "Table I"
    poses_rad: tuple[Pair, ...] = ((0.0, 0.0), (math.radians(30.0), math.radians(30.0)))
    axes: tuple[Axis, ...] = (Axis.X, Axis.Y)
    stiffnesses_n_per_m: tuple[float, ...] = (500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
    other_axis_stiffness_n_per_m: float | None = None
    predicted_displacement_m: float = 0.030
    range_m: float = 0.030
    step_m: float = 0.002
    cycles: int = 3
    settle_s: float = 0.15
    sample_s: float = 0.05
    carriage_speed_m_per_s: float = 0.040
    method: AnyMethod = Method.PAPER
    control_period_s: float = 0.002
    ramp_s: float = 0.3
    force_limit_n: float = 150.0
    cooldown_above_c: float = 55.0
    cooldown_to_c: float = 40.0

    def __post_init__(self) -> None:  # noqa: C901 - one flat check per field
        if not self.cooldown_to_c <= self.cooldown_above_c:
            raise ValueError("cooldown_to_c must not exceed cooldown_above_c")
        if not self.poses_rad or not self.axes or not self.stiffnesses_n_per_m:
            raise ValueError("a protocol needs at least one pose, axis and stiffness")
        for k in (*self.stiffnesses_n_per_m, self.other_axis_stiffness_n_per_m or 1.0):
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"stiffnesses must be positive, got {k}")
        positive = (
            "range_m",
            "step_m",
            "sample_s",
            "carriage_speed_m_per_s",
            "control_period_s",
            "ramp_s",
            "force_limit_n",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError("settle_s must be non-negative")
        if not (math.isfinite(self.predicted_displacement_m) and self.predicted_displacement_m):
            raise ValueError("predicted_displacement_m must be a non-zero distance")
        if self.step_m > self.range_m:
            raise ValueError("step_m must not exceed range_m")
        ratio = self.range_m / self.step_m
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("range_m must be a whole number of steps")
        if self.cycles < 1:
            raise ValueError("cycles must be at least 1")
        if self.sample_s < self.control_period_s:
            raise ValueError("sample_s must cover at least one control period")

    # ------------------------------------------------------------------ expansion

    def tests(self) -> list[TestSpec]:
        """The tests in Table I's order: pose, axis, stiffness."""
        out: list[TestSpec] = []
        for q in self.poses_rad:
            for axis in self.axes:
                for k in self.stiffnesses_n_per_m:
                    other = self.other_axis_stiffness_n_per_m
                    out.append(TestSpec(len(out) + 1, q, axis, k, k if other is None else other))
        return out

    def path_s_m(self) -> FloatArray:
        """The distinct stops −range … +range (for the mapper's force profile), m."""
        n = round(self.range_m / self.step_m)
        return np.linspace(-n * self.step_m, n * self.step_m, 2 * n + 1)

    def stops(self) -> list[Stop]:
        """The carriage's stops: 0, then per cycle 0 → +r → 0 → −r → 0 (without the repeated 0)."""
        n = round(self.range_m / self.step_m)
        h = self.step_m
        stops = [Stop(0, 0, 0.0, BACK)]
        for c in range(self.cycles):
            legs = (
                [(i * h, OUT) for i in range(1, n + 1)]
                + [(i * h, BACK) for i in range(n - 1, -1, -1)]
                + [(-i * h, OUT) for i in range(1, n + 1)]
                + [(-i * h, BACK) for i in range(n - 1, -1, -1)]
            )
            base = len(stops)
            stops.extend(Stop(base + j, c, s, b) for j, (s, b) in enumerate(legs))
        return stops

    def displacement_vector_m(self, spec: TestSpec) -> Pair:
        """The predicted displacement d for a test, base frame, m."""
        u = spec.direction
        d = self.predicted_displacement_m
        return (d * u[0], d * u[1])

    def nominal_duration_s(self) -> float:
        """Simulated/real time the protocol needs, without ramps and set-up, s."""
        n_stops = len(self.stops())
        per_stop = self.step_m / self.carriage_speed_m_per_s + self.settle_s + self.sample_s
        return len(self.tests()) * (n_stops * per_stop + self.ramp_s)

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data (enums as their values)."""
        data = dataclasses.asdict(self)
        data["poses_rad"] = [list(q) for q in self.poses_rad]
        data["poses_deg"] = [[math.degrees(a) for a in q] for q in self.poses_rad]
        data["axes"] = [a.value for a in self.axes]
        data["stiffnesses_n_per_m"] = list(self.stiffnesses_n_per_m)
        data["method"] = self.method.value
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ValidationProtocol:
        """Inverse of :meth:`to_json` (unknown keys are an error)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k != "poses_deg"}
        unknown = set(values) - fields
        if unknown:
            raise ValueError(f"unknown protocol fields: {sorted(unknown)}")
        if "poses_rad" in values:
            values["poses_rad"] = tuple((float(q[0]), float(q[1])) for q in values["poses_rad"])
        if "axes" in values:
            values["axes"] = tuple(Axis(a) for a in values["axes"])
        if "stiffnesses_n_per_m" in values:
            values["stiffnesses_n_per_m"] = tuple(float(k) for k in values["stiffnesses_n_per_m"])
        if "method" in values:
            values["method"] = parse_method(values["method"])
        return cls(**values)


TABLE_I = ValidationProtocol()
"""The paper's protocol: 24 tests (2 poses × 2 axes × 6 stiffnesses), mapped for +30 mm,
−30 … +30 mm in 2 mm steps, out and back, three cycles, ``paper`` method."""
