"""The stiffness validation experiment: protocol, runner, analysis, report (layer: backend
validation; needs the control process's arm interface, not the web service).

Public surface::

    from backend.validation import TABLE_I, ValidationProtocol, run_protocol, SimRig
    from backend.validation import sim_rig_config, SimPreset, write_report, load_run

    rig = SimRig(sim_rig_config(SimPreset.IDEAL))
    result = run_protocol(TABLE_I, rig, run_dir=Path("runs/a"), progress=print, cancel=event.is_set)
    write_report(Path("runs/a"))

CLI: ``python -m backend.validation run RUN_DIR`` / ``python -m backend.validation report RUN_DIR``.
"""

from backend.validation.analysis import LinearFit, QuadraticFit, TestAnalysis, analyse_test
from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.protocol import TABLE_I, Stop, TestSpec, ValidationProtocol
from backend.validation.report import write_report
from backend.validation.rig import HardwareRig, Rig, RigSetupError, SimRig
from backend.validation.runner import (
    Progress,
    RunResult,
    RunStatus,
    TestResult,
    TestStatus,
    load_run,
    run_protocol,
)

__all__ = [
    "TABLE_I",
    "HardwareRig",
    "LinearFit",
    "Progress",
    "QuadraticFit",
    "Rig",
    "RigSetupError",
    "RunResult",
    "RunStatus",
    "SimPreset",
    "SimRig",
    "Stop",
    "TestAnalysis",
    "TestResult",
    "TestSpec",
    "TestStatus",
    "ValidationProtocol",
    "analyse_test",
    "load_run",
    "run_protocol",
    "sim_rig_config",
    "write_report",
]
