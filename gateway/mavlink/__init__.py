"""MAVLink vehicle (issue 4): ground stations and MAVLink APIs fly the simulated quadrotor through it.

Functional core: ``frames`` (NED/FRD <-> ENU/FLU), ``modes`` (PX4 / ArduPilot mode numbers),
``param_store`` (parameter store) and ``flight`` (flight manager, target, shaper and the tick producing the
controller's ``Reference``). Thin shell: ``vehicle`` (protocols, telemetry), MAVLink in ``receiver`` and out
``sender`` over the endpoints of ``transport``.
"""
