"""The project's numba kernels: how they are declared, compiled and loaded (the one place).

A kernel is declared with :func:`kernel` and its argument types. Nothing is compiled at import:
:func:`load` compiles the kernels of the given modules, or loads them from numba's cache, in
the order they are declared, and says how far it got (for the progress a first start shows).
Why it is done this way, measured on the 2-vCPU machine (docs/sitl.md "Cold start"):

- **One specialisation per kernel.** Typed lazily, numba compiles a copy of a kernel for every
  literal integer argument of its calls (one helper had 11 copies). With the argument types
  given, and compilation disabled once loaded, there is exactly one, and a caller that passes
  another type is a compile error instead of a silent recompile.
- **Helpers have no CPython wrapper** (``entry=False``): it costs ~70 ms of compile per kernel,
  and only kernels call them. Calling one from Python would crash the interpreter, so tests go
  through :func:`from_python`.
- **A process loads what it needs, when it needs it.** The autopilot answers states with its
  ground kernels while its flight kernels compile in a child process; ``load(...,
  compile=False)`` tells from the cache alone whether anything is missing.
- **LLVM at -O1** (``NUMBA_OPT``, unless set): the kernels are straight-line float arithmetic on
  tuples, where -O3 buys little (plant step 17.9 us at -O3, 18.7 us at -O1; the planner's
  sample() 1.4 vs 2.3 us, its replans within noise; the one-process scenario's real-time factor
  within noise) and costs 20-40 % more compile time (the plant's kernels 9.6 vs 6.8 s).

- **A variant is compiled only where it is used.** A kernel may have signatures that belong to a
  *variant* (``variants={"outdoor": ...}``), loaded only with ``"module:variant"``. A variant's
  signature passes ``None`` where the default passes a value, or the other way round, and numba
  prunes a branch on ``arg is None`` before typing: the outdoor estimator's GNSS, barometer and
  magnetometer code is not compiled for the indoor profile (3 of its 9 s of a first start).

Declaration order is load order: a kernel must be declared after the kernels it calls, in the
same module or in a module loaded before it (a violation fails the load, it cannot go unseen).
"""

from __future__ import annotations

import importlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, cast

_OPT_FROM_USER = "NUMBA_OPT" in os.environ
os.environ.setdefault("NUMBA_OPT", "1")

import numba  # noqa: E402  (after NUMBA_OPT)
from numba.core import config as _numba_config  # noqa: E402
from numba.core import sigutils  # noqa: E402
from numba.core.compiler_lock import global_compiler_lock  # noqa: E402

# numba was imported before us? (config.OPT is set by numba's config reloader at import: pyright can't see it)
if not _OPT_FROM_USER and int(_numba_config.OPT) != 1:  # pyright: ignore[reportAttributeAccessIssue]
    _numba_config.OPT = _numba_config._OptLevel(1)  # pyright: ignore[reportAttributeAccessIssue]

OPTIONS = dict(cache=True, nogil=True)
# names in signature strings besides numba's own (f8, i8, b1, f8[::1], ...): 3-vectors, 3x3
# matrices (tuples of rows) and quaternions, all tuples of floats
V3 = numba.types.UniTuple(numba.float64, 3)
M3 = numba.types.UniTuple(V3, 3)
Q4 = numba.types.UniTuple(numba.float64, 4)
_NAMES = {"V3": V3, "M3": M3, "Q4": Q4}


@dataclass
class Kernel:
    """One declared kernel: its dispatcher and the argument types it is compiled for."""

    module: str
    name: str
    dispatcher: Any  # a numba Dispatcher: load() uses its private parts (_cache, _can_compile), not in its stubs
    signatures: tuple[str, ...]  # argument tuples, e.g. "(V3, f8[::1], P)"
    types: dict[str, Callable[[], object]]  # names used in them that are known only at load (P: a NamedTuple)
    entry: bool
    variants: dict[str, tuple[str, ...]] = field(default_factory=dict)  # more signatures, loaded with "module:name"

    def signatures_of(self, variant: str | None = None) -> tuple[str, ...]:
        """The default signatures (variant None), or those of one variant."""
        return self.signatures if variant is None else self.variants.get(variant, ())

    def arg_types(self, variant: str | None = None) -> list[tuple]:
        names = {**vars(numba.types), **_NAMES, **{k: f() for k, f in self.types.items()}}
        out = []
        for text in self.signatures_of(variant):
            args, _ = sigutils.normalize_signature(eval(text, {}, names))  # as numba parses signatures
            out.append(tuple(args))
        return out


_REGISTRY: dict[str, list[Kernel]] = {}


def kernel(*signatures: str, entry: bool = False, lazy: bool = False, types: dict | None = None,
           variants: dict[str, str | tuple[str, ...]] | None = None, **options) -> Callable:
    """Declare a kernel compiled for the given argument types, e.g. ``"(V3, f8[::1], P)"``, with
    ``types={"P": f}`` for names whose numba type is known only at load time (``f()`` returns it).

    ``entry``: called from Python (it gets the CPython wrapper). ``lazy``: not loaded by
    :func:`load`, but compiled at its first call, for kernels only tests and tools call (they keep
    the wrapper). ``variants``: more signatures by variant name, loaded only with
    ``load(["module:name"])`` (a kernel may have only those). Extra ``options`` go to numba (e.g.
    ``error_model``)."""
    var = {name: (sig,) if isinstance(sig, str) else tuple(sig) for name, sig in (variants or {}).items()}
    if not (signatures or var) and not lazy:
        raise ValueError("kernel(): give the argument types (one specialisation per kernel)")

    def decorate(func):
        if lazy:
            # numba's stubs lack the no_*_wrapper options and can't match **OPTIONS to their TypedDict
            return numba.njit(no_cfunc_wrapper=True, **OPTIONS, **options)(func)  # pyright: ignore[reportCallIssue]
        d = numba.njit(no_cpython_wrapper=not entry, no_cfunc_wrapper=True,  # pyright: ignore[reportCallIssue]
                       **OPTIONS, **options)(func)
        d._can_compile = False  # only load() compiles, and only the declared types (numba's own flag)
        _REGISTRY.setdefault(func.__module__, []).append(
            Kernel(func.__module__, func.__name__, d, signatures, dict(types or {}), entry, var))
        return d

    return decorate


@dataclass
class Progress:
    """How far a load is: kernels done of total, how many of them had to be compiled."""

    done: int = 0
    total: int = 0
    compiled: int = 0
    current: str = ""
    seconds: float = 0.0
    missing: list[str] = field(default_factory=list)  # compile=False: the first kernel not in the cache


def _spec(spec: str) -> tuple[str, str | None]:
    """"module" (its default signatures) or "module:variant" (that variant's)."""
    module, _, variant = spec.partition(":")
    return module, variant or None


def kernels_of(modules: Iterable[str]) -> list[Kernel]:
    """The kernels declared in these modules (imported here), in load order; with "module:variant",
    those that have signatures of that variant."""
    return [k for k, _ in _with_variants(modules)]


def _with_variants(modules: Iterable[str]) -> list[tuple[Kernel, str | None]]:
    out: list[tuple[Kernel, str | None]] = []
    for spec in dict.fromkeys(modules):  # each once, in order
        m, variant = _spec(spec)
        importlib.import_module(m)
        out += [(k, variant) for k in _REGISTRY.get(m, []) if k.signatures_of(variant)]
    return out


def count(modules: Iterable[str]) -> int:
    return sum(len(k.signatures_of(v)) for k, v in _with_variants(modules))


def _from_cache(k: Kernel, args: tuple) -> bool:
    """Load one specialisation from numba's cache, as Dispatcher.compile does before compiling."""
    d = k.dispatcher
    cres = d._cache.load_overload(args, d.targetctx)
    if cres is None:
        return False
    d.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
    d.add_overload(cres)
    return True


_LOCK = threading.Lock()
_LOADED: set[str] = set()  # modules whose kernels are all loaded


def load(modules: Iterable[str], compile: bool = True,
         progress: Callable[[Progress], None] | None = None) -> Progress:
    """Load the kernels of ``modules`` (in order) from the cache, compiling what is not there.

    ``compile=False`` stops at the first kernel that is not cached (``Progress.missing``), having
    loaded the ones before it. ``progress`` is called after each kernel."""
    modules = tuple(dict.fromkeys(modules))
    if all(m in _LOADED for m in modules):
        return Progress()
    ks = _with_variants(modules)
    p = Progress(total=sum(len(k.signatures_of(v)) for k, v in ks))
    t0 = time.perf_counter()
    held = _ModuleLock()
    with _LOCK, global_compiler_lock:
        try:
            for k, variant in ks:
                for args in k.arg_types(variant):
                    p.current = f"{k.module}.{k.name}"
                    d = k.dispatcher
                    if args not in d.overloads and not _from_cache(k, args):
                        if not compile:
                            p.missing.append(p.current)
                            p.seconds = time.perf_counter() - t0
                            return p
                        # One process compiles a module at a time: another that started with it
                        # (the plant and the autopilot share vec3) waits, then loads from the cache.
                        if held.take(k.module) and _from_cache(k, args):
                            pass
                        else:
                            d._can_compile = True
                            try:
                                d.compile(args)
                            finally:
                                d._can_compile = False
                            p.compiled += 1
                    p.done += 1
                    p.seconds = time.perf_counter() - t0
                    if progress is not None:
                        progress(p)
        finally:
            held.release()
        _LOADED.update(modules)
    return p


class _ModuleLock:
    """An advisory file lock (flock) per module being compiled, shared by the processes of one JIT
    cache: a cold start's plant and autopilot both need vec3, and compiled it twice (1.9 s each,
    on one core one after the other). Released on exit, and by the kernel if the process dies."""

    def __init__(self) -> None:
        self.module: str | None = None
        self.fd: int | None = None

    def take(self, module: str) -> bool:
        """Hold module's lock (waiting for it); True if it had to wait (the cache may have it now)."""
        if self.module == module:
            return False
        self.release()
        import fcntl

        # next to the module's cache files: NUMBA_CACHE_DIR, else the module's __pycache__ (numba's)
        # (a kernel's module is a file: numba caches it)
        cache = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
            os.path.dirname(os.path.abspath(cast(str, sys.modules[module].__file__))), "__pycache__")
        try:
            os.makedirs(cache, exist_ok=True)
            self.fd = os.open(os.path.join(cache, f"{module}.jit-lock"), os.O_CREAT | os.O_RDWR, 0o600)
        except OSError:  # no lock then: at worst both compile, as before
            return False
        self.module = module
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return False
        except OSError:
            fcntl.flock(self.fd, fcntl.LOCK_EX)
            return True

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # (closing releases the flock)
        self.fd, self.module = None, None


def loaded(modules: Iterable[str]) -> bool:
    """Are all the kernels of these modules loaded in this process?"""
    return all(m in _LOADED for m in modules)


def entry(k, variant: str | None = None) -> Callable:
    """The compiled entry point of a loaded entry kernel with one signature (of its default, or of
    one variant): a call without numba's dispatch, which types every argument on every call (for
    a NamedTuple of 20 fields, such as a controller or plant configuration, 4-8 us, more than
    some kernels take).

    It does not check the arguments: the 1 kHz paths pass it only buffers they own, of exactly
    the declared types (a wrong dtype or layout would be read as if it were right)."""
    decl = next((d for ks in _REGISTRY.values() for d in ks if d.dispatcher is k), None)
    if decl is None:
        raise RuntimeError(f"{k.__name__}: not a declared kernel")
    want = decl.arg_types(variant)
    if len(want) != 1:
        raise RuntimeError(f"{k.__name__}: {len(want)} signatures of variant {variant}, expected 1")
    cres = k.overloads.get(want[0])
    if cres is None:
        raise RuntimeError(f"{k.__name__}{'' if variant is None else ':' + variant}: not loaded (jit.load first)")
    return cres.entry_point


_SHIMS: dict[int, Callable] = {}


def from_python(k) -> Callable:
    """A Python-callable version of a helper kernel (which has no CPython wrapper), for tests: a
    small kernel that calls it, typed at its first call. Load the helper's module first."""
    if id(k) not in _SHIMS:
        @numba.njit(cache=False)
        def shim(*args):
            return k(*args)

        _SHIMS[id(k)] = shim
    return _SHIMS[id(k)]


class FromPython:
    """Attribute access to a module's helper kernels through :func:`from_python` (tests)."""

    def __init__(self, module) -> None:
        self._module = module

    def __getattr__(self, name: str) -> Callable:
        return from_python(getattr(self._module, name))


def main(argv: list[str] | None = None) -> int:
    """``python -m tricopter_common.jit MODULE...``: load (compile) those modules' kernels, printing
    ``done total compiled name`` per kernel on stdout (the autopilot reads it from its child)."""
    modules = list(sys.argv[1:] if argv is None else argv)

    def show(p: Progress) -> None:
        print(p.done, p.total, p.compiled, p.current, flush=True)

    p = load(modules, progress=show)
    print(f"done {p.done} {p.total} {p.compiled} {p.seconds:.2f}", flush=True)
    return 0


if __name__ == "__main__":  # run the registry of the module the kernels import, not this __main__ copy
    from tricopter_common.jit import main as _main

    sys.exit(_main())
