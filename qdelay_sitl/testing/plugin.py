"""pytest plugin of qdelay-sitl (registered as the ``pytest11`` entry point ``qdelay_sitl``, so installing
the package is enough): fixtures that start plant and gateway as real processes for a test.

Fixtures:

* ``sitl_factory``: ``sitl_factory(scenario=..., payload_kg=..., delay={...}, mode=..., controller=...,
  identity=..., duration_s=..., ...)`` (the fields of ``SitlOptions``) starts one instance in its own
  directory under the test's ``tmp_path`` and returns its ``Sitl`` handle; call it more than once for
  several independent vehicles. ``sitl_factory(vehicles=N, ...)`` with N > 1 starts a fleet over one Zenoh
  router (``qdelay-sitl up --vehicles N``) and returns a ``FleetSitl``; ``.vehicles[i]`` is vehicle
  ``uav{i+1}`` with the per-vehicle API of ``Sitl`` (a ``Sitl``'s ``.vehicles`` is ``[itself]``).
* ``sitl``: one instance with the options of the test's ``@pytest.mark.sitl(...)`` marker (or an indirect
  parametrisation's ``request.param`` dict) over the defaults.

Every instance is stopped in the fixture's finalizer, whatever the test did: SIGTERM to each process
group (the processes flush their logs), SIGKILL after a grace period, reap, close the Zenoh observer. A
failed test gets the tails of the processes' output in its report.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:  # imported in the fixtures: a run that uses none pays nothing
    from qdelay_sitl.testing.handle import Sitl
    from qdelay_sitl.testing.options import SitlOptions


def pytest_configure(config) -> None:
    config.addinivalue_line(
        "markers",
        "sitl(**options): options of the `sitl` fixture (qdelay_sitl.testing.SitlOptions fields: scenario, "
        "payload_kg, delay, mode, controller, identity, duration_s, vehicles, ...)",
    )


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    rep = yield
    if rep.when == "call":
        item.stash[_CALL_FAILED] = rep.failed
    return rep


_CALL_FAILED = pytest.StashKey[bool]()


def _options(**kw) -> SitlOptions:
    from qdelay_sitl.testing.options import SitlOptions

    try:
        return SitlOptions(**kw).check()
    except TypeError as e:  # an unknown keyword: say which ones exist
        from dataclasses import fields

        names = ", ".join(f.name for f in fields(SitlOptions))
        raise TypeError(f"{e} (sitl options: {names})") from None


@pytest.fixture
def sitl_factory(request, tmp_path):
    """Start SITL instances (``sitl_factory(**SitlOptions fields) -> Sitl``); all are stopped afterwards."""
    from qdelay_sitl.testing.handle import Sitl

    made: list = []

    def make(**kw) -> Sitl:
        opts = _options(**kw)
        if opts.vehicles > 1:
            from qdelay_sitl.testing.fleet import FleetSitl

            handle = FleetSitl(opts, tmp_path / f"sitl{len(made)}")
        else:
            handle = Sitl(opts, tmp_path / f"sitl{len(made)}")
        made.append(handle)
        return handle.start()

    yield make
    failed = request.node.stash.get(_CALL_FAILED, False)
    errors = []
    for h in reversed(made):
        try:
            h.stop()
        except Exception as e:  # noqa: BLE001 - stop every instance, then report
            errors.append(e)
        if failed and h.files is not None:
            request.node.add_report_section("teardown", f"sitl {h.files.directory.name} logs", h.logs(60))
    if errors:
        raise errors[0]


@pytest.fixture
def sitl(request, sitl_factory) -> Sitl:
    """One SITL instance with the options of ``@pytest.mark.sitl(...)`` / ``request.param``."""
    kw: dict = {}
    for mark in reversed(list(request.node.iter_markers("sitl"))):  # closest marker wins
        if mark.args:
            raise TypeError("@pytest.mark.sitl takes keyword options only, e.g. sitl(delay={...})")
        kw.update(mark.kwargs)
    kw.update(getattr(request, "param", None) or {})
    return sitl_factory(**kw)
