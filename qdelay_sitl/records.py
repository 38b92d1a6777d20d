"""Building frozen dataclass records on the per-step path (no I/O).

A frozen dataclass's ``__init__`` sets its fields one ``object.__setattr__`` at a time; for the records made
every control step in each process (a decoded wire ``Message``, the gateway's ``Command`` and on-grid
``Reference``) that was measured at ~1.8 us for the 10 fields of a ``Message`` and ~1 us for 4 fields, against
~0.35-0.5 us for filling the instance's ``__dict__`` at once (issue 9, lockstep benchmark)."""

from __future__ import annotations

from typing import TypeVar

T = TypeVar("T")
_new_object = object.__new__


def frozen_record(cls: type[T], fields: dict) -> T:
    """``cls(**fields)`` for a frozen dataclass with ``__dict__`` (no slots), no ``__post_init__`` and
    ``fields`` naming every field: the same instance (equal, same repr, still immutable), built without the
    per-field ``__init__``. Tests compare it with the constructor's (tests/test_wire.py,
    tests/test_gateway_core.py), so a field added to the class and not here fails them."""
    obj = _new_object(cls)
    obj.__dict__.update(fields)
    return obj
