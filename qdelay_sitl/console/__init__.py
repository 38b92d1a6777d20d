"""The console scripts ``qdelay-plant`` (``console/plant.py``) and ``qdelay-gateway`` (``console/gateway.py``),
pyproject ``[project.scripts]``: each process started with the whole SITL config checked.

A process package reads only its own table (``plant/settings.py``, ``gateway/settings.py``) and may not import
the other's. A SITL config holds both, and whoever starts one process from it (a compose service, a unit file,
a user at a shell) should learn of a broken ``[gateway]`` table when the plant starts too, not only when the
other service does. So these entry points, the one place besides the tools that sees both packages, hand the
process's ``main`` the reader of both tables (``qdelay_sitl.console.settings.with_settings``): an unknown key,
a wrong type or a value out of range in either table is one ``ConfigError`` naming ``plant.<key>`` /
``gateway.<key>`` and exit 2, before a Zenoh session opens. ``python -m plant.process`` / ``python -m
gateway.process`` (what ``up``, ``fly`` and the testing kit start, after checking both tables themselves) read
their own table only. Each module also names the process's ``build_parser``: the arguments the script takes.
"""
