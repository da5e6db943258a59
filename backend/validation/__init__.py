"""The stiffness validation experiment: protocol, runner, analysis, report (layer: backend
validation; needs the control process's arm interface, not the web service).

Public surface::

    from backend.validation import TABLE_I, ValidationProtocol, run_protocol, SimRig
    from backend.validation import sim_rig_config, SimPreset, write_report

CLI: ``python -m backend.validation run RUN_DIR`` / ``python -m backend.validation report RUN_DIR``.
"""
