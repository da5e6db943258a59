"""Clinical operations shared by the REST routes and the 3D view (layer: backend app, below the
routes).

A route module or :mod:`backend.app.viewer` calls these; they never import a route, and no
route imports another (``tests/backend/app/test_import_graph.py``). They raise the domain's
exceptions (:mod:`backend.app.services.errors`, :class:`~backend.app.sessions.SessionConflictError`,
:class:`~backend.app.robot.RobotUnavailableError`); :mod:`backend.app.api.errors` turns those
into HTTP answers in one place.

- :mod:`~backend.app.services.mapping`: a stiffness request mapped under the clinic's or a
  patient's caps, with the patient's workspace check.
- :mod:`~backend.app.services.prescriptions`: retiring the active prescription, changing a
  running session's prescription (the REST route and the view's Apply).
"""
