"""Where compiled kernels come from: numba's JIT, or one ahead-of-time module.

Every kernel is declared with :func:`njit` (numba's options, e.g.
``@njit(cache=True, nogil=True)``) and runs through numba's JIT, except in a
process that asked for a fast start (:func:`prefer_ahead_of_time`: the CLI's
short commands, ``smofinder-query``).  Loading numba and its cached code
costs about a second and a half in a fresh process, far more than a query, so
such a process runs the kernels from ``smofinder/_kernels*.so`` instead: one
extension module that ``python -m smofinder.warmup`` (run by ``make``)
compiles with numba's ``pycc`` from the very kernels and argument types the
warm-up used, with the same options (``nogil`` releases the GIL there too),
for any processor of this architecture.  Its kernels run about 10 % slower
than the JIT's, which compiles for this very processor: long runs
(``serve``, ``index``, the Python API) keep the JIT.  A call
falls back to the JIT — numba is imported once, and every kernel of the
process switches to it — when that module is missing, was built from other
sources than the ones running (a SHA-256 of every ``.py`` file of the package
is kept beside it), for another numpy or Python, or has no
entry for the call's argument types (dtype, dimensions, layout, writability
of each array; type of each scalar).

The JIT's on-disk cache is a folder of its own for each state of the
package's sources (:func:`_cache_folder`), so no kernel ever runs code
cached from other sources.

``SMOFINDER_COMPILED=jit`` (or ``aot``) forces one way for every process;
``auto`` (the default) is as above.  Both ways compile the same functions,
so they give the same answers; a distance may differ in its last bit, because
the kernels compiled with ``fastmath`` (:mod:`smofinder.feature.distance`)
are vectorized for this processor by the JIT and for any of its architecture
ahead of time.  ``tests/unit/test_compiled.py`` runs a query both ways.
"""
from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import shutil
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable

PACKAGE = Path(__file__).resolve().parents[1]  # the smofinder package
MODULE = "_kernels"  #: the ahead-of-time module's name (``smofinder._kernels``)
TABLE = PACKAGE / f"{MODULE}.json"  #: what the module holds and what it was built from

_lock = threading.RLock()
_mode: str | None = None  # "aot" or "jit", decided at the first call of a kernel
_fast_start = False  # prefer_ahead_of_time() was called
_aot_table: dict[str, dict[tuple, Callable]] = {}  # kernel name -> argument key -> compiled function
_kernels: list["Kernel"] = []


def njit(**options) -> Callable[[Callable], Any]:
    """``numba.njit(**options)``, compiled ahead of time where it can be (see the module docstring)."""
    def wrap(func: Callable) -> Any:
        k = Kernel(func, options)
        _kernels.append(k)
        return k.dispatcher if _mode == "jit" else k
    return wrap


class Kernel:
    """A kernel before the process has chosen how to run it; calls go to the
    ahead-of-time build or, after :func:`use_jit`, to its numba dispatcher."""

    def __init__(self, func: Callable, options: dict):
        self.py_func, self.options = func, options
        self.name = f"{func.__module__}.{func.__qualname__}"
        self._dispatcher = None
        functools.update_wrapper(self, func)

    @property
    def dispatcher(self):
        """The numba dispatcher (numba imported on first use)."""
        if self._dispatcher is None:
            import numba
            with _lock:
                if self._dispatcher is None:
                    self._dispatcher = numba.njit(**self.options)(self.py_func)
        return self._dispatcher

    def __call__(self, *args, **kwargs):
        if _mode is None:
            _choose()
        if _mode == "aot" and not kwargs:
            compiled = _aot_table.get(self.name, {}).get(tuple(map(arg_key, args)))
            if compiled is not None:
                return compiled(*args)
            use_jit()
        return self.dispatcher(*args, **kwargs)

    def __repr__(self) -> str:
        return f"<kernel {self.name}>"


def arg_key(value) -> tuple | str | None:
    """What selects a compiled version: ``(dtype, ndim, layout, writable)`` of an
    array (layout ``C``, ``F`` or ``A`` as numba types it), the dtype of a scalar."""
    import numpy as np

    if isinstance(value, np.ndarray):
        layout = "C" if value.flags.c_contiguous else "F" if value.flags.f_contiguous else "A"
        return (value.dtype.str, value.ndim, layout, bool(value.flags.writeable))
    if isinstance(value, bool):
        return "|b1"
    if isinstance(value, int):
        return "<i8"
    if isinstance(value, float):
        return "<f8"
    if isinstance(value, np.generic):
        return value.dtype.str
    return None


def _numba_key(t) -> tuple | str | None:
    """:func:`arg_key` of a numba type (``None`` for a type ``arg_key`` never gives)."""
    from numba import types
    from numba.np.numpy_support import as_dtype

    try:
        if isinstance(t, types.Array):
            return (as_dtype(t.dtype).str, t.ndim, t.layout, bool(t.mutable))
        if isinstance(t, (types.Integer, types.Float, types.Boolean)):
            return as_dtype(t).str
    except NotImplementedError:
        pass
    return None


@functools.lru_cache(maxsize=1)
def sources_digest() -> str:
    """SHA-256 over every ``.py`` file of the package (names and bytes), once a process."""
    h = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def prefer_ahead_of_time() -> None:
    """Start this process's kernels from the ahead-of-time module, if it can serve them
    (a short command: the JIT's second and a half of loading would outweigh its speed)."""
    global _fast_start
    _fast_start = True


def _choose() -> None:
    global _mode
    with _lock:
        if _mode is not None:
            return
        wanted = os.environ.get("SMOFINDER_COMPILED", "auto")
        if wanted == "jit" or (wanted == "auto" and (not _fast_start or "numba" in sys.modules)):
            use_jit()
            return
        try:
            _load_aot()
        except Exception as e:  # missing, stale or broken: the JIT does the same work
            if wanted == "aot":
                raise RuntimeError(f"SMOFINDER_COMPILED=aot, but the ahead-of-time kernels cannot be used: {e}") from None
            use_jit()
            return
        _mode = "aot"


def stale_reason() -> str | None:
    """Why the ahead-of-time module cannot serve this process (``None``: it can)."""
    import numpy as np

    try:
        table = json.loads(TABLE.read_text())
    except (OSError, ValueError):
        return f"no {TABLE.name} (python -m smofinder.warmup builds it)"
    if table.get("numpy") != np.__version__ or table.get("python") != sys.version:
        return f"{TABLE.name} was built for another numpy or Python"
    if table.get("sources") != sources_digest():
        return f"{TABLE.name} was built from other sources"
    return None


def _load_aot() -> None:
    reason = stale_reason()
    if reason is not None:
        raise RuntimeError(f"{reason}; run python -m smofinder.warmup")
    table = json.loads(TABLE.read_text())
    module = importlib.import_module(f"smofinder.{MODULE}")
    for name, versions in table["kernels"].items():
        _aot_table[name] = {_from_json(key): getattr(module, symbol) for key, symbol in versions}


def _from_json(key: list) -> tuple:
    return tuple(tuple(k) if isinstance(k, list) else k for k in key)


def use_jit() -> None:
    """Run every kernel through numba's JIT from now on (numba imported here)."""
    global _mode
    with _lock:
        _mode = "jit"
        _cache_folder()
        for k in _kernels:
            k.dispatcher  # noqa: B018 — made before any is compiled, so callers see dispatchers
        # kernels call kernels through their modules' globals: numba must find dispatchers there
        for name, module in list(sys.modules.items()):
            if name == "smofinder" or name.startswith("smofinder."):
                for attr, value in list(vars(module).items()):
                    if isinstance(value, Kernel):
                        setattr(module, attr, value.dispatcher)


def _cache_folder() -> None:
    """Point numba's on-disk cache at ``smofinder/__pycache__/numba-DIGEST``, a folder of
    these very sources (:func:`sources_digest`), and remove the folders of other sources,
    unless ``NUMBA_CACHE_DIR`` says where.  Numba keys a cached kernel by its own file
    alone, while a kernel compiles in the kernels it calls from other files: after
    ``query/dtw.py`` changed, the cached ``query/scoring.py`` kernels still ran the old
    DTW recurrence beside new ones (their costs 7e-16 apart, which a test caught)."""
    from numba.core import config

    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    folder = PACKAGE / "__pycache__" / f"numba-{sources_digest()[:16]}"
    config.CACHE_DIR = str(folder)
    for old in folder.parent.glob("numba-*"):
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)


def build(output_dir: Path = PACKAGE) -> int:
    """Compile, ahead of time, every version of every kernel this process has
    run through the JIT, into ``smofinder/_kernels*.so`` and its table;
    returns the number of versions.  The old module is replaced only once the
    new one is built."""
    import numpy as np
    from numba.core.cpu import FastMathOptions
    from numba.pycc import CC
    import numba.pycc.compiler as pycc_compiler

    staging = Path(tempfile.mkdtemp(prefix=".kernels-", dir=output_dir))
    cc = CC(MODULE)
    cc.output_dir = str(staging)
    cc.verbose = False
    kernels: dict[str, list] = {}
    options_of: dict[Any, dict] = {}
    for k in _kernels:
        if k._dispatcher is None or k.options.get("inline") == "always":
            continue
        for i, cres in enumerate(k._dispatcher.overloads.values()):
            key = [_numba_key(t) for t in cres.signature.args]
            if None in key:
                continue
            symbol = f"{k.name.replace('.', '__')}__{i}"
            cc.export(symbol, cres.signature)(k.py_func)
            options_of[k.py_func] = k.options
            kernels.setdefault(k.name, []).append([key, symbol])
    if not kernels:
        raise RuntimeError("no kernel has run in this process: nothing to compile")

    # pycc compiles every export with one set of default flags; give each the options of
    # its kernel, as numba.njit would: nogil (the GIL released), error_model, fastmath
    compile_extra = pycc_compiler.compile_extra

    def with_options(typingctx, targetctx, func, args, return_type, flags, locals, **kw):
        flags = flags.copy()
        for option, value in options_of.get(func, {}).items():
            if option == "nogil":
                flags.release_gil = bool(value)
            elif option == "error_model":
                flags.error_model = value
            elif option == "fastmath":
                flags.fastmath = FastMathOptions(value)
            elif option not in ("cache", "inline"):
                raise ValueError(f"{func.__qualname__}: option {option}={value!r} is not carried to the ahead-of-time build")
        return compile_extra(typingctx, targetctx, func, args, return_type, flags, locals, **kw)

    pycc_compiler.compile_extra = with_options
    try:
        cc.compile()
    finally:
        pycc_compiler.compile_extra = compile_extra
    table = {"numpy": np.__version__, "python": sys.version, "sources": sources_digest(), "kernels": kernels}
    try:
        (built,) = staging.glob(f"{MODULE}.*")
        (staging / TABLE.name).write_text(json.dumps(table, indent=1))
        for old in output_dir.glob(f"{MODULE}.*"):
            if old != output_dir / TABLE.name:
                old.unlink()
        os.replace(built, output_dir / built.name)
        os.replace(staging / TABLE.name, output_dir / TABLE.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return sum(len(v) for v in kernels.values())
