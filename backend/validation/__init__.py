"""The stiffness validation experiment: protocol, runner, analysis, report (layer: backend
validation; needs the control process's arm interface, not the web service).

Public surface::

    from backend.validation import TABLE_I, ValidationProtocol, run_protocol, SimRig
    from backend.validation import sim_rig_config, SimPreset, write_report, load_run

    rig = SimRig(sim_rig_config(SimPreset.IDEAL))
    result = run_protocol(TABLE_I, rig, run_dir=Path("runs/a"), progress=print, cancel=event.is_set)
    write_report(Path("runs/a"))

    # identification and compensation (the non-ideal arm)
    from backend.validation import identify_transmission, save_transmission, transmission_file
    ident = identify_transmission(rig)
    save_transmission(Path("transmission.json"), transmission_file(ident))
    protocol = dataclasses.replace(TABLE_I, method=COMPENSATED)
    run_protocol(protocol, rig, transmission=load_transmission(Path("transmission.json")))

CLI: ``python -m backend.validation run RUN_DIR`` / ``… report RUN_DIR`` / ``… identify FILE``.
"""

from backend.stiffness.compensated import COMPENSATED
from backend.validation.analysis import LinearFit, QuadraticFit, TestAnalysis, analyse_test
from backend.validation.identification import (
    IdentificationError,
    IdentificationProtocol,
    IdentificationResult,
    identify_transmission,
)
from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.protocol import TABLE_I, AnyMethod, Stop, TestSpec, ValidationProtocol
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
from backend.validation.transmission_file import (
    load_transmission,
    save_transmission,
    transmission_file,
)

__all__ = [
    "COMPENSATED",
    "TABLE_I",
    "AnyMethod",
    "HardwareRig",
    "IdentificationError",
    "IdentificationProtocol",
    "IdentificationResult",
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
    "identify_transmission",
    "load_run",
    "load_transmission",
    "run_protocol",
    "save_transmission",
    "sim_rig_config",
    "transmission_file",
    "write_report",
]
