"""MAVLink vehicle (issue 4): ground stations and MAVLink APIs fly the simulated quadrotor through it.

Functional core: ``frames`` (NED/FRD <-> ENU/FLU), ``modes`` (PX4 / ArduPilot mode numbers),
``params`` (parameter store), ``shaper`` and ``flight`` (flight manager producing the controller's
``Reference``). Thin shell: ``vehicle`` (pymavlink endpoints, telemetry, protocols).
"""
