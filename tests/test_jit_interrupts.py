"""A Ctrl-C that lands inside numba's compile stops the command cleanly (KeyboardInterrupt), never as a
printed traceback followed by ``RuntimeError: no compiled object yet`` (``jit._KeptInterrupts``)."""

from __future__ import annotations

import sys

import pytest

from qdelay_sitl import jit


class _RaisesInDel:
    """An object whose finaliser raises: Python reports that through ``sys.unraisablehook``, as it reports an
    exception raised in LLVM's ctypes callback while numba compiles."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def __del__(self) -> None:
        raise self.exc


def _unraisable(exc: BaseException) -> None:
    obj = _RaisesInDel(exc)
    del obj


def test_an_interrupt_swallowed_inside_a_compile_is_raised_again_and_not_printed(capsys):
    def compile_losing_the_object(_sig):
        _unraisable(KeyboardInterrupt())  # Ctrl-C inside LLVM's callback: dropped by Python
        raise RuntimeError("no compiled object yet for <Library 'command'>")  # what numba's cache save then says

    wrapped = jit._compile_keeping_interrupts(compile_losing_the_object)
    with pytest.raises(KeyboardInterrupt):
        wrapped(("float64",))
    assert "Traceback" not in capsys.readouterr().err
    assert sys.unraisablehook is not jit._INTERRUPTS._unraisable  # put back


def test_an_interrupt_in_a_compile_that_still_finishes_is_raised_after_it(capsys):
    calls = []

    def inner(_sig):
        _unraisable(KeyboardInterrupt())
        calls.append("inner")
        return "compiled"

    def outer(sig):
        calls.append(jit._compile_keeping_interrupts(inner)(sig))  # a callee compiled inside its caller
        return "outer"

    with pytest.raises(KeyboardInterrupt):
        jit._compile_keeping_interrupts(outer)(("int64",))
    assert calls == ["inner", "compiled"]  # the nested compile ran to its end; the interrupt came at the outermost
    assert "Traceback" not in capsys.readouterr().err


def test_a_compile_without_an_interrupt_is_unchanged_and_other_unraisables_still_reach_the_hook():
    seen = []
    before = sys.unraisablehook
    sys.unraisablehook = lambda u: seen.append(type(u.exc_value).__name__)
    try:
        def compile_fn(sig):
            _unraisable(ValueError("not an interrupt"))
            return ("ok", sig)

        assert jit._compile_keeping_interrupts(compile_fn)(("x",)) == ("ok", ("x",))
        with pytest.raises(RuntimeError, match="not an interrupt's"):
            jit._compile_keeping_interrupts(lambda _s: (_ for _ in ()).throw(RuntimeError("not an interrupt's")))(())
    finally:
        hook, sys.unraisablehook = sys.unraisablehook, before
    assert seen == ["ValueError"]
    assert hook is not jit._INTERRUPTS._unraisable


def test_kernels_compile_through_the_wrapper():
    @jit.kernel
    def _twice(x):
        return 2.0 * x

    assert _twice(1.5) == 3.0
    assert _twice.compile.__wrapped__.__self__ is _twice
