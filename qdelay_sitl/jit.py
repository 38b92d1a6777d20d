"""``kernel``: ``numba.njit(cache=True)`` whose on-disk cache is keyed on every source file it compiles in.

Numba's own cache checks only the timestamp of the file that defines the function. A kernel that calls
kernels of other modules (the batched runner's ``_fly_runs`` calls ``control/laws.py``, which calls
``rotations.py``, ...) compiles those callees into its own machine code, so after an edit to a callee's
module numba loaded the old code and a run returned the old numbers until ``__pycache__`` was deleted.

Here the cache index key also carries a SHA-256 of the *contents* of every module the kernel depends on:
its own module and, transitively, every project module it takes a name from (a kernel it calls, or a
constant such as ``layout.CP_KIND`` that numba freezes at compile time). An edit to any of them gives a
new key, so the next run compiles afresh and caches that. Modules outside this project (numpy, math)
are keyed by numba's own version check.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import re
import sys
import types
from collections.abc import Iterator
from pathlib import Path

from numba import njit
from numba.core.caching import FunctionCache
from numba.core.dispatcher import Dispatcher

#: Top-level packages whose modules count as dependencies (others are keyed by their versions).
PROJECT_PACKAGES = ("qdelay_sitl", "plant", "gateway")


def _own(module_name: str | None) -> bool:
    return bool(module_name) and module_name.split(".")[0] in PROJECT_PACKAGES


def _import_map(module: types.ModuleType) -> dict[str, frozenset[str]]:
    """Name bound by ``from X import name`` / ``import X`` -> the project modules X it may come from."""
    path = getattr(module, "__file__", None)
    return _import_map_of_file(path) if path else {}


_FROM_IMPORT = re.compile(r"^[ \t]*from[ \t]+([A-Za-z_][\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([^\n]*)", re.M)


def _aliases(names: str) -> list[tuple[str, str]]:
    """``a, b as c`` (parenthesised, over lines, with comments) -> [(a, a), (b, c)]."""
    names = re.sub(r"#[^\n]*", "", names).replace("(", " ").replace(")", " ").replace("\\\n", " ")
    out = []
    for part in names.split(","):
        words = part.split()
        if len(words) == 3 and words[1] == "as":
            out.append((words[0], words[2]))
        elif len(words) == 1:
            out.append((words[0], words[0]))
    return out


@functools.cache
def _import_map_of_file(path: str) -> dict[str, frozenset[str]]:
    """Read once per process and file (a process starts with every kernel loading its cache), by a scan of
    the import statements' lines rather than a parse of the file: parsing the 11 files the runner's kernel
    depends on took about a tenth of a warm 10 s run's whole process. The scan may also see an import
    written in a docstring;
    that only adds a module to the key (a cache miss more after an edit to it, never a stale load), and a
    name imported from two modules maps to both (tests/test_jit_cache.py checks it covers the parse)."""
    text = Path(path).read_text()
    out: dict[str, set[str]] = {}
    for m in _FROM_IMPORT.finditer(text):
        if _own(m.group(1)):
            names = m.group(2) if m.group(2).startswith("(") else m.group(2).split(";")[0]
            for _name, alias in _aliases(names):
                out.setdefault(alias, set()).add(m.group(1))
    for m in _IMPORT.finditer(text):
        for name, alias in _aliases(m.group(1).split(";")[0]):
            if _own(name):
                out.setdefault(alias if alias != name else name.split(".")[0], set()).add(name)
    return {name: frozenset(mods) for name, mods in out.items()}


def _names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            names |= _names(c)
    return names


@functools.cache
def _resolved(path: str) -> Path:
    """``Path(path).resolve()``, once per file and process (a kernel's dependencies were resolved ~250 times)."""
    return Path(path).resolve()


def dependency_files(py_func: types.FunctionType) -> list[Path]:
    """Source files a kernel's compiled code depends on: its module and, transitively, every project module
    it (or a project kernel it calls) takes a global name from."""
    seen_funcs: set[int] = set()
    files: set[Path] = set()
    stack = [py_func]
    while stack:
        fn = stack.pop()
        if id(fn) in seen_funcs:
            continue
        seen_funcs.add(id(fn))
        module = sys.modules.get(fn.__module__)
        if module is None or not getattr(module, "__file__", None):
            continue
        files.add(_resolved(module.__file__))
        imports = _import_map(module)
        for name in _names(fn.__code__):
            for dep_name in sorted(imports.get(name, ())):
                dep = sys.modules.get(dep_name) or _import_quietly(dep_name)
                if getattr(dep, "__file__", None):
                    files.add(_resolved(dep.__file__))
            value = fn.__globals__.get(name)
            if isinstance(value, Dispatcher) and _own(value.py_func.__module__):
                stack.append(value.py_func)
    return sorted(files)


def _import_quietly(name: str) -> types.ModuleType | None:
    """The module ``name`` (None if the scan saw a name that is not one: an import in a docstring)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


@functools.cache
def _file_digest(path: Path) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


def sources_digest(py_func: types.FunctionType) -> str:
    """SHA-256 over the paths and contents of :func:`dependency_files` (each file read once per process:
    the sources a process compiles are the ones it imported at start)."""
    h = hashlib.sha256()
    for f in dependency_files(py_func):
        h.update(str(f).encode())
        h.update(_file_digest(f))
    return h.hexdigest()


def _rebuild_env_unimported(modname: str, consts: list, env_name: str):  # noqa: ANN202 - numba's Environment
    """Numba's ``environment._rebuild_env`` (called by the pickle of a cached kernel, once per function compiled
    into it) without importing a numba module that is not imported yet, only to hand its ``__dict__`` to the
    environment: the runner's kernel carries functions of ``numba.np.arrayobj``, ``arraymath``, ``linalg``,
    ``numba.cpython.unicode``, ..., whose import was ~0.06 s of CPU, a third of the kernel's load, in a warm
    10 s ``run``. An environment's globals are read only by object-mode code (``pylowering``), which a
    nopython kernel has none of; its constants (what nopython code reads, to raise or to box) are restored as
    numba restores them. Project modules are imported by then and get their own dictionary, as in numba."""
    from numba.core.environment import Environment, lookup_environment

    env = lookup_environment(env_name)
    if env is not None:
        return env
    module = sys.modules.get(modname)
    if module is None and not modname.startswith("numba."):
        module = importlib.import_module(modname)
    env = Environment(module.__dict__ if module is not None else {"__name__": modname})
    env.consts[:] = consts
    env.env_name = env_name
    Environment._memo[env_name] = env
    return env


def _same_parameters(f, g) -> bool:
    """True if ``f`` and ``g`` take the same parameters: numba's private ``_rebuild_env`` is replaced only while
    it is the function ``_rebuild_env_unimported`` was written against (another numba loads as numba does)."""
    import inspect

    try:
        return list(inspect.signature(f).parameters) == list(inspect.signature(g).parameters)
    except (TypeError, ValueError):
        return False


class SourceKeyedCache(FunctionCache):
    """Numba's function cache with the dependency sources' digest added to every index key.

    The digest is taken at the first compile or cache load (all modules are imported by then), so it
    describes the sources that compile actually reads."""

    def __init__(self, py_func: types.FunctionType) -> None:
        super().__init__(py_func)
        self._digest: str | None = None

    def load_overload(self, sig, target_context):  # noqa: ANN001 - numba's signature
        """Numba's load, without its ``target_context.refresh()`` first: that imports and installs every
        implementation registry numba has (~0.3 s of a warm 10 s ``run``'s whole process, a third of it),
        which only a compile needs (numba's compiler refreshes the context itself). Loading machine code
        needs the runtime (NRT) the cached code calls, initialised here as the refresh would have."""
        from numba.core import environment
        from numba.core.runtime import rtsys

        rtsys.initialize(target_context)
        rebuild = environment._rebuild_env
        if _same_parameters(rebuild, _rebuild_env_unimported):  # a numba whose pickle calls it as we know
            environment._rebuild_env = _rebuild_env_unimported  # what the cached data's pickle calls, by name
        try:
            with self._guard_against_spurious_io_errors():
                return self._load_overload(sig, target_context)
        finally:
            environment._rebuild_env = rebuild
        return None  # the guard swallowed an I/O error: compile instead

    def _index_key(self, sig, codegen):  # noqa: ANN001 - numba's signature
        if self._digest is None:
            self._digest = sources_digest(self._py_func)
        return (*super()._index_key(sig, codegen), self._digest)


def cache_folder(py_func: types.FunctionType) -> Path | None:
    """The folder numba keeps the cache of ``py_func``'s kernels in, made if missing: ``NUMBA_CACHE_DIR``, the
    ``__pycache__`` beside its source, or numba's user-wide cache when that one cannot be written (numba's own
    choice, ``FunctionCache.cache_path``). None if numba finds none. For what is cached beside the kernels
    (``control/lyapunov.py``: P of a controller's gains)."""
    try:
        return Path(FunctionCache(py_func).cache_path)
    except RuntimeError:  # numba's "no locator available": no folder to cache in
        return None


class _CacheOnFirstUse:
    """A kernel's ``SourceKeyedCache``, built when the dispatcher first asks its cache anything (a compile or a
    load): building one looks for its cache folder and tries a write there, ~0.3 ms per kernel, and a
    ``run`` imports 69 kernels to load one (``runner._fly_runs``, its callees compiled into it)."""

    def __init__(self, dispatcher: Dispatcher) -> None:
        self._dispatcher = dispatcher

    def __getattr__(self, name: str):  # noqa: ANN204 - whatever the cache's attribute is
        cache = SourceKeyedCache(self._dispatcher.py_func)
        self._dispatcher._cache = cache
        return getattr(cache, name)


class _KeptInterrupts:
    """Ctrl-C / SIGTERM (``KeyboardInterrupt``, ``cli.interrupts_raise``) that arrived while numba compiled.

    LLVM hands a compiled object to numba through a ctypes callback; a KeyboardInterrupt raised in it is
    *unraisable*: Python printed it as a traceback and dropped it, numba then failed to cache the kernel
    with ``RuntimeError: no compiled object yet``, and an interrupted first ``margin`` or ``reproduce`` ended
    in a traceback (exit 1) instead of the clean stop (exit 130). Inside ``compiling()`` such an interrupt
    is kept, not printed, and raised again as a KeyboardInterrupt when numba returns or fails."""

    def __init__(self) -> None:
        self.depth = 0
        self.kept = 0
        self._hook = None

    def _unraisable(self, unraisable) -> None:  # noqa: ANN001 - sys.UnraisableHookArgs
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            self.kept += 1
        elif self._hook is not None:
            self._hook(unraisable)

    @contextlib.contextmanager
    def compiling(self) -> Iterator[None]:
        if self.depth == 0:
            self._hook, sys.unraisablehook, self.kept = sys.unraisablehook, self._unraisable, 0
        self.depth += 1
        try:
            yield
        except RuntimeError:
            if self.kept:
                raise KeyboardInterrupt from None
            raise
        finally:
            self.depth -= 1
            if self.depth == 0:
                sys.unraisablehook, self._hook = self._hook, None
        if self.kept and self.depth == 0:
            raise KeyboardInterrupt


_INTERRUPTS = _KeptInterrupts()


def _compile_keeping_interrupts(compile_fn):  # noqa: ANN001, ANN202 - a dispatcher's bound compile
    @functools.wraps(compile_fn)
    def compile_(sig):  # noqa: ANN001, ANN202 - numba's signature and its entry point
        with _INTERRUPTS.compiling():
            return compile_fn(sig)

    return compile_


def kernel(fn=None, **options):
    """``@kernel`` / ``@kernel(parallel=True)``: ``numba.njit(cache=True, **options)`` with the cache keyed
    on the sources of every project module the kernel compiles in (see the module docstring)."""

    def wrap(f):
        dispatcher = njit(**options)(f)  # not cache=True: numba's own FunctionCache would be built, then replaced
        dispatcher._cache = _CacheOnFirstUse(dispatcher)
        dispatcher.compile = _compile_keeping_interrupts(dispatcher.compile)  # numba calls self.compile(sig)
        return dispatcher

    return wrap(fn) if fn is not None else wrap
