"""Compiled twins of the numeric kernels (numba), from one source.

A *kernel* is a plain Python function over floats, ints, bools and flat
containers indexed by int (a ``list`` on the pure-Python path, a float64
``numpy`` array on the compiled one), written in the subset numba compiles
(no objects, no exceptions for control flow: a kernel returns a status code
and the Python shell around it raises). The module that defines it keeps
calling the Python function: that is the reference and the fallback.
:func:`compiled` returns numba's compiled twin of the same source (or None),
so there is never a second copy of the math::

    @kernel
    def rhs(...): ...             # the one copy
    @kernel
    def advance(...): ... rhs(...) ...   # calls the other kernel by its global name

    twin = compiled(advance)      # numba.njit(cache=True) of advance, with rhs compiled too

* ``HIL_NO_JIT=1`` (also ``true``/``yes``): :func:`compiled` returns None and
  numba is never imported (what the test VM sets: there a compile costs ~27 s
  per process start).
* Without numba, or when compiling or loading the cache fails, it returns None
  and logs one warning: the caller uses the Python function, same results.
* :func:`specialise` makes a variant of a kernel with some of the kernels it
  calls replaced (a law variant's hooks): same code object, other globals.

The on-disk cache (numba's ``cache=True``) lives in a directory named by a
digest of the sources it was compiled from: every ``.py`` file of every
package that holds the kernel or one it calls, and the variant's hooks.
numba itself only checks the file of the function it compiles, so an edit of
a kernel in another file would otherwise reuse stale machine code; closures
are avoided for the same reason (numba keys a closure's cache entry on its
pickled cell contents, which for a compiled callee change in every process:
every start would compile again and grow the index). A directory names
its kernel (file ``kernel``); compiling a kernel into a new directory
removes the older ones of that kernel (:func:`prune_stale`).
"""
from __future__ import annotations

import contextlib
import hashlib
import inspect
import logging
import os
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.common.process import sigint_deferred

log = logging.getLogger(__name__)

JIT_ENV = "HIL_NO_JIT"
_KERNELS: dict[Callable, tuple[tuple[str, Callable], ...]] = {}  # kernel -> its hooks
_COMPILED: dict[Callable, Any] = {}  # kernel -> dispatcher (None: unavailable)


def jit_disabled() -> bool:
    """True when ``HIL_NO_JIT`` asks for the pure-Python paths."""
    return os.environ.get(JIT_ENV, "").strip().lower() in ("1", "true", "yes")


def kernel(fn: Callable) -> Callable:
    """Register ``fn`` as a kernel (returned unchanged: Python calls cost nothing extra)."""
    _KERNELS.setdefault(fn, ())
    return fn


def specialise(fn: Callable, name: str, **hooks: Callable) -> Callable:
    """A variant of kernel ``fn`` named ``name`` in which the global names in
    ``hooks`` call other kernels: the same code object with other globals (a
    law variant overriding its base's hooks, as a subclass would a method)."""
    for hook_name, hook in hooks.items():
        if hook_name not in fn.__code__.co_names:
            raise ValueError(f"{fn.__qualname__} calls no {hook_name!r}")
        if hook not in _KERNELS:
            raise ValueError(f"hook {hook_name}={hook!r} is not a kernel")
    namespace = dict(fn.__globals__)
    namespace.update(hooks)
    variant = types.FunctionType(fn.__code__, namespace, fn.__name__, fn.__defaults__,
                                 fn.__closure__)
    variant.__qualname__ = fn.__qualname__
    variant.__doc__ = f"{fn.__qualname__} as {name}"
    _KERNELS[variant] = tuple(sorted(hooks.items()))
    return variant


def _called_kernels(fn: Callable) -> list[Callable]:
    return [obj for name in fn.__code__.co_names
            if (obj := fn.__globals__.get(name)) is not None and _is_kernel(obj) and obj is not fn]


def _is_kernel(obj: Any) -> bool:
    try:
        return obj in _KERNELS
    except TypeError:  # unhashable
        return False


def _closure(fn: Callable) -> list[Callable]:
    """``fn`` and every kernel it calls, transitively."""
    seen: list[Callable] = []
    todo = [fn]
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.append(f)
            todo.extend(_called_kernels(f))
    return seen


def source_files(fn: Callable) -> list[Path]:
    """The files the compiled code of ``fn`` depends on: every ``.py`` file of
    the packages of ``fn`` and of the kernels it calls (transitively)."""
    files: set[Path] = set()
    for f in _closure(fn):
        files.update(Path(inspect.getfile(f)).resolve().parent.glob("*.py"))
    return sorted(files)


def kernel_identity(fn: Callable, signature: Any = None) -> str:
    """What a compiled twin is, whatever its sources say: the kernel, the hooks
    of a variant and the signature (two cache directories of one identity are
    two versions of the same code)."""
    hooks: list[str] = []
    for f in _closure(fn):
        hooks += [f"{f.__qualname__}:{n}={h.__module__}.{h.__qualname__}"
                  for n, h in _KERNELS.get(f, ())]
    return repr((f"{fn.__module__}.{fn.__qualname__}", sorted(hooks), str(signature)))


def source_digest(fn: Callable, signature: Any = None) -> str:
    """A digest of what the compiled code of ``fn`` depends on: every ``.py``
    file of the packages of ``fn`` and of the kernels it calls, the hooks of
    a variant, the signature."""
    hooks: list[str] = []
    for f in _closure(fn):
        hooks += [f"{f.__qualname__}:{n}={h.__module__}.{h.__qualname__}"
                  for n, h in _KERNELS.get(f, ())]
    digest = hashlib.sha256()
    for path in source_files(fn):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(repr((sorted(hooks), str(signature))).encode())
    return digest.hexdigest()[:16]


IDENTITY_FILE = "kernel"  # in each jit-<digest> directory: its kernel_identity


def prune_stale(cache_dir: Path, identity: str) -> list[Path]:
    """Mark ``cache_dir`` as holding ``identity`` and remove the other
    ``jit-*`` directories beside it that hold the same identity (compiled from
    older sources: an edit would otherwise leave one directory per version).
    A directory another version is still loading from is only a cache: that
    process compiles again, or falls back to Python with one warning."""
    import shutil

    removed: list[Path] = []
    with contextlib.suppress(OSError):
        cache_dir.mkdir(parents=True, exist_ok=True)
        (cache_dir / IDENTITY_FILE).write_text(identity)
        for other in cache_dir.parent.glob("jit-*"):
            if other == cache_dir or not other.is_dir():
                continue
            try:
                same = (other / IDENTITY_FILE).read_text() == identity
            except OSError:
                continue  # unmarked (an older release's layout): left alone
            if same:
                shutil.rmtree(other, ignore_errors=True)
                removed.append(other)
    if removed:
        log.info("removed %d stale compiled-code cache(s) of %s", len(removed),
                 identity.split("'")[1])
    return removed


def _cache_base(fn: Callable) -> Path:
    """Where the digest directories go: ``NUMBA_CACHE_DIR`` if set, else the
    ``__pycache__`` beside the kernel's source (numba's own default), else
    (read-only install) the user's cache directory."""
    from numba.core import config as numba_config

    # numba sets its settings at import from the environment: attributes mypy cannot see
    config: Any = numba_config
    if config.CACHE_DIR:
        return Path(config.CACHE_DIR)
    beside = Path(inspect.getfile(fn)).resolve().parent / "__pycache__"
    with contextlib.suppress(OSError):
        beside.mkdir(exist_ok=True)
    if os.access(beside, os.W_OK):
        return beside
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(home) / "hil-can-stack" / "numba"


@contextlib.contextmanager
def _cache_dir(path: Path):
    """numba's cache directory while a dispatcher is made (it is read then)."""
    from numba.core import config as numba_config

    config: Any = numba_config  # (settings set at import: see _cache_base)
    previous = config.CACHE_DIR
    config.CACHE_DIR = str(path)
    try:
        yield
    finally:
        config.CACHE_DIR = previous


def _compile(fn: Callable, signature: Any, numba: Any, cache_dir: Path) -> Any:
    """numba dispatcher of ``fn`` whose kernel calls resolve to compiled twins."""
    namespace = dict(fn.__globals__)
    for name in fn.__code__.co_names:
        obj = namespace.get(name)
        if obj is not None and obj is not fn and _is_kernel(obj):
            namespace[name] = _compile(obj, None, numba, cache_dir)
    twin = types.FunctionType(fn.__code__, namespace, fn.__name__, fn.__defaults__,
                              fn.__closure__)
    twin.__qualname__ = fn.__qualname__
    # numba swallows a KeyboardInterrupt raised in its compiler's callbacks (and
    # goes on): a Ctrl-C waits until the twin is compiled or loaded
    with _cache_dir(cache_dir), sigint_deferred():
        if signature is None:  # a callee: typed and compiled inside its caller
            return numba.njit(cache=True)(twin)
        return numba.njit(signature, cache=True)(twin)  # loads or compiles now


def compiled(fn: Callable, signature: Callable[[Any], Any] | None = None) -> Any:
    """The compiled twin of kernel ``fn`` (a numba dispatcher), or None
    (``HIL_NO_JIT``, no numba, or it failed: one warning). ``signature(numba)``
    returns numba's signature: given, the twin is compiled (or loaded from the
    cache) here, and calls convert ints to floats instead of compiling again."""
    if jit_disabled():
        return None
    if fn in _COMPILED:
        return _COMPILED[fn]
    twin = None
    numba: Any
    try:
        import numba
    except ImportError:  # optional: the pure-Python path is the same source
        numba = None
    if numba is not None:
        try:
            sig = signature(numba) if signature is not None else None
            base = _cache_base(fn)
            cache_dir = base / f"jit-{source_digest(fn, sig)}"
            fresh = not (cache_dir / IDENTITY_FILE).is_file()
            twin = _compile(fn, sig, numba, cache_dir)
            if fresh:
                prune_stale(cache_dir, kernel_identity(fn, sig))
        except Exception as exc:  # noqa: BLE001 - any compiler or cache failure
            log.warning("numba cannot compile %s (%s: %s); using the pure-Python path",
                        fn.__qualname__, type(exc).__name__, exc)
            twin = None
    _COMPILED[fn] = twin
    return twin


def forget(fn: Callable) -> None:
    """Drop the compiled twin of ``fn`` (after it failed at run time)."""
    _COMPILED[fn] = None
