"""Control laws shared by both sides of the link.

They live in ``qdelay_sitl`` (not ``gateway``) because with ``split = "outer"`` the attitude loop runs
onboard, in the plant process, and ``plant``/``gateway`` may share only ``qdelay_sitl``.
"""
