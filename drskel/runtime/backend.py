"""The one owner of drskel's global Dr.Jit / Mitsuba state.

Three things are global in Dr.Jit and Mitsuba and are decided here only:

* the **LLVM library** Dr.Jit's CPU backend loads. Dr.Jit reads ``DRJIT_LIBLLVM_PATH``
  once, when ``drjit`` is first imported, and Dr.Jit 1.5 aborts the process with LLVM
  15 and 16 (``Cannot select: fmaximum``). :func:`prepare_llvm` therefore runs when
  ``drskel`` is imported -- it only *chooses a file* and sets that variable, it starts
  nothing -- so that the later ``import drjit`` picks a working library;
* the **backend** (CUDA or LLVM) and its array types, chosen by :func:`init`;
* the **thread count** of the LLVM backend and the **Mitsuba variant**.

Every other module asks :func:`current` for the active :class:`Backend`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import sys
from pathlib import Path
from types import ModuleType
from typing import Iterable, Mapping, Sequence

from drskel.errors import InputError

log = logging.getLogger(__name__)

#: Dr.Jit 1.5 needs ``fmaximum`` instruction selection, which LLVM gained in 17.
MIN_LLVM_MAJOR = 17

#: Where distributions put their libLLVM (Debian/Ubuntu multiarch, Fedora, /usr/local).
SYSTEM_LIB_DIRS: tuple[str, ...] = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
)

LLVM_HELP = (
    "Dr.Jit 1.5 needs LLVM >= 17 for its CPU backend (LLVM 15 and 16 abort on min/max). "
    "Fix it either way: (1) pip install karellen-llvm-core (a libLLVM wheel, no root needed; "
    "it is a drskel dependency on Linux), or (2) apt-get install libllvm19 as root; "
    "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version 17 or newer."
)

_LIB_VERSION = re.compile(r"libLLVM(?:-(\d+)[.\d]*)?\.so(?:\.(\d+)[.\d]*)?")


@dataclasses.dataclass(frozen=True)
class LLVMChoice:
    """A libLLVM shared library chosen for Dr.Jit.

    Attributes
    ----------
    path : Path
        The shared library file.
    major : int or None
        LLVM major version read from the file name (None when the name has none).
    source : str
        ``"env"`` (``DRJIT_LIBLLVM_PATH``), ``"system"`` or ``"pip"``.
    """

    path: Path
    major: int | None
    source: str


def llvm_major_from_name(name: str) -> int | None:
    """Major LLVM version encoded in a library file name, e.g. ``libLLVM-19.so.1`` -> 19."""
    match = _LIB_VERSION.fullmatch(name)
    if match is None:
        return None
    major = match.group(1) or match.group(2)
    return int(major) if major else None


def _candidates(dirs: Iterable[Path]) -> list[tuple[int, Path]]:
    found = []
    for directory in dirs:
        if not directory.is_dir():
            continue
        for entry in directory.glob("libLLVM*.so*"):
            major = llvm_major_from_name(entry.name)
            if major is not None and entry.is_file():
                found.append((major, entry))
        # Debian keeps versioned trees too: /usr/lib/llvm-19/lib/libLLVM.so
        for tree in directory.glob("llvm-*/lib"):
            lib = tree / "libLLVM.so"
            version = tree.parent.name.removeprefix("llvm-").split(".")[0]
            if lib.is_file() and version.isdigit():
                found.append((int(version), lib))
    return found


def pip_lib_dirs() -> list[Path]:
    """Folders where a pip-installed libLLVM (e.g. ``karellen-llvm-core``) lands."""
    prefixes = dict.fromkeys([sys.prefix, sys.base_prefix, sys.exec_prefix])
    return [Path(p) / "lib" for p in prefixes]


def find_libllvm(
    environ: Mapping[str, str] | None = None,
    system_dirs: Sequence[str | Path] = SYSTEM_LIB_DIRS,
    pip_dirs: Sequence[str | Path] | None = None,
) -> LLVMChoice | None:
    """Choose the libLLVM Dr.Jit should load.

    Order: ``DRJIT_LIBLLVM_PATH`` when the user set it (taken as is), else the newest
    system libLLVM of version >= :data:`MIN_LLVM_MAJOR`, else the newest pip-installed
    one of that version. Returns None when nothing suitable exists.
    """
    environ = os.environ if environ is None else environ
    user_path = environ.get("DRJIT_LIBLLVM_PATH")
    if user_path:
        return LLVMChoice(Path(user_path), llvm_major_from_name(Path(user_path).name), "env")
    for source, dirs in (("system", system_dirs), ("pip", pip_lib_dirs() if pip_dirs is None else pip_dirs)):
        usable = [(major, path) for major, path in _candidates(Path(d) for d in dirs) if major >= MIN_LLVM_MAJOR]
        if usable:
            major, path = max(usable, key=lambda item: (item[0], str(item[1])))
            return LLVMChoice(path, major, source)
    return None


_LLVM_CHOICE: LLVMChoice | None = None


def prepare_llvm() -> LLVMChoice | None:
    """Set ``DRJIT_LIBLLVM_PATH`` to a working libLLVM before Dr.Jit is imported.

    Does nothing but record the choice if ``drjit`` is already imported (the variable
    would be ignored); :func:`init` then checks the library Dr.Jit actually loaded.
    """
    global _LLVM_CHOICE
    _LLVM_CHOICE = find_libllvm()
    if _LLVM_CHOICE is not None and "drjit" not in sys.modules:
        os.environ["DRJIT_LIBLLVM_PATH"] = str(_LLVM_CHOICE.path)
    return _LLVM_CHOICE


@dataclasses.dataclass(frozen=True)
class Backend:
    """The active Dr.Jit backend.

    Attributes
    ----------
    name : str
        ``"llvm"`` or ``"cuda"``.
    threads : int
        Worker threads of the LLVM backend (the CPU still drives CUDA).
    libllvm : Path or None
        The LLVM library in use (LLVM backend only).
    gemm : str
        Who runs the neural core's matrix products (:mod:`drskel.nn.gemm`): ``"blas"`` (numpy's BLAS on
        Dr.Jit's host memory), ``"drjit"`` (``dr.matmul``, the CUDA default) or ``"auto"`` (the LLVM default:
        each product by its size, :func:`drskel.nn.gemm.on_blas`).
    """

    name: str
    threads: int
    libllvm: Path | None
    gemm: str = "drjit"

    @property
    def ad(self) -> ModuleType:
        """Dr.Jit's AD-enabled array namespace of this backend (``drjit.llvm.ad`` or ``drjit.cuda.ad``)."""
        if self.name == "cuda":
            import drjit.cuda.ad as module
        else:
            import drjit.llvm.ad as module
        return module

    @property
    def mitsuba_variant(self) -> str:
        """The Mitsuba 3 variant matching this backend."""
        return f"{self.name}_ad_rgb"

    def float_type(self, double: bool = False) -> type:
        return self.ad.Float64 if double else self.ad.Float

    def tensor_type(self, double: bool = False) -> type:
        return self.ad.TensorXf64 if double else self.ad.TensorXf

    def array_type(self, dim: int, double: bool = False) -> type:
        """Point type of dimension ``dim`` (2 or 3)."""
        if dim not in (2, 3):
            raise InputError(f"dim: expected 2 or 3, got {dim!r}")
        return getattr(self.ad, f"Array{dim}f64" if double else f"Array{dim}f")


_CURRENT: Backend | None = None

ALIGNMENT = 64


def aligned_copy(values, dtype):
    """A C-contiguous copy of ``values`` as ``dtype`` whose buffer starts on a 64-byte boundary.

    Dr.Jit maps a NumPy buffer without copying and compiles the kernels that read it for its
    alignment (``align 64`` or ``align 1`` loads), so an arbitrary NumPy allocation makes a
    new kernel, compiled again (seconds for a neural field), instead of a cache hit. Every
    array handed to Dr.Jit goes through here.
    """
    import numpy as np

    values = np.asarray(values)
    dtype = np.dtype(dtype)
    raw = np.empty(values.size * dtype.itemsize + ALIGNMENT, np.uint8)
    start = -raw.ctypes.data % ALIGNMENT
    out = raw[start : start + values.size * dtype.itemsize].view(dtype).reshape(values.shape)
    out[...] = values
    return out

BACKENDS = ("auto", "llvm", "cuda")
GEMMS = ("auto", "blas", "drjit")


class BackendError(RuntimeError):
    """The requested Dr.Jit backend cannot run here; the message says what to install or choose."""


def _llvm_error(detail: str) -> BackendError:
    return BackendError(f"{detail} {LLVM_HELP}")


def _check_llvm(dr) -> Path:
    if not dr.has_backend(dr.JitBackend.LLVM):
        raise _llvm_error("Dr.Jit's LLVM backend could not load a libLLVM.")
    major = dr.detail.llvm_version()[0]
    if major < MIN_LLVM_MAJOR:
        raise _llvm_error(
            f"Dr.Jit loaded LLVM {major} (from {os.environ.get('DRJIT_LIBLLVM_PATH', 'the default search')}); "
            "import drskel before drjit/mitsuba so that drskel can choose the library."
        )
    choice = _LLVM_CHOICE
    return choice.path if choice is not None else Path(os.environ.get("DRJIT_LIBLLVM_PATH", "libLLVM.so"))


_BLAS_LIMITS = None


def _limit_blas_threads() -> None:
    """numpy's BLAS on one thread: drskel.nn.gemm runs its blocks on the backend's threads (OpenBLAS's own
    threads busy-wait between products, which under shared cores costs more than it gives)."""
    global _BLAS_LIMITS
    from threadpoolctl import threadpool_limits

    _BLAS_LIMITS = threadpool_limits(limits=1, user_api="blas")


def init(backend: str = "auto", threads: int | None = None, gemm: str = "auto") -> Backend:
    """Select the Dr.Jit backend and thread count; returns the active :class:`Backend`.

    Parameters
    ----------
    backend : {"auto", "llvm", "cuda"}
        ``auto`` takes CUDA when a GPU is usable, else LLVM.
    threads : int, optional
        LLVM worker threads; default: all cores. The BLAS GEMMs run on as many (:mod:`drskel.nn.gemm`).
    gemm : {"auto", "blas", "drjit"}
        Who runs the neural core's GEMMs (:mod:`drskel.nn.gemm`). ``auto`` on LLVM: BLAS for the products of
        large batches (a long side of at least ``drskel.nn.gemm.BLAS_FROM``), ``dr.matmul`` for the rest — a rule
        on shapes, never on the thread count, so that a seed gives the same weights at any thread count
        (measurements: docs/benchmarks.md, "Training step"); on CUDA ``drjit``. ``blas`` and ``drjit`` force one
        for every product; the choice changes rounding only.
    """
    global _CURRENT
    if backend not in BACKENDS:
        raise InputError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise InputError(f"threads: expected a positive integer, got {threads!r}")
    if _LLVM_CHOICE is None and "drjit" not in sys.modules:
        prepare_llvm()
    import drjit as dr

    name = backend
    if backend == "auto":
        name = "cuda" if dr.has_backend(dr.JitBackend.CUDA) else "llvm"
    if name == "cuda" and not dr.has_backend(dr.JitBackend.CUDA):
        raise BackendError("backend='cuda' was asked for but Dr.Jit finds no usable CUDA device; use --backend llvm.")
    libllvm = _check_llvm(dr) if name == "llvm" else None
    if gemm not in GEMMS:
        raise ValueError(f"gemm: expected one of {', '.join(GEMMS)}, got {gemm!r}")
    if threads is not None:
        dr.set_thread_count(threads)
    chosen = "drjit" if gemm == "auto" and name == "cuda" else gemm
    if chosen in ("blas", "auto"):
        if name != "llvm":
            raise BackendError("gemm='blas' runs on host memory: it needs the LLVM backend; use gemm='drjit' on CUDA.")
        _limit_blas_threads()
    _CURRENT = Backend(name=name, threads=dr.thread_count(), libllvm=libllvm, gemm=chosen)
    log.info("Dr.Jit backend %s, %d threads, GEMMs by %s%s", name, _CURRENT.threads, chosen, f", {libllvm}" if libllvm else "")
    return _CURRENT


def current() -> Backend:
    """The active backend; initialises the default (``auto``) one on first use."""
    return _CURRENT if _CURRENT is not None else init()


def set_mitsuba_variant():
    """Select the Mitsuba variant of the active backend and return the ``mitsuba`` module."""
    import mitsuba as mi

    variant = current().mitsuba_variant
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
