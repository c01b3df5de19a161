"""Compile CasADi functions to C with gcc and cache the shared objects on disk.

The fast NMPC backend evaluates its QP data (a few tens of thousands of scalar operations) in
compiled C instead of CasADi's virtual machine: 20x faster per call. Compiling takes seconds,
so the artefacts are cached:

* **Key.** The SHA-256 of a fingerprint of everything the generated code depends on (the source
  files of the modules that write the problem, the URDF, the problem's structure, the CasADi
  version, the platform) and of the compiler command. Any change in the problem changes the
  key, so a stale artefact is never loaded, and a cached artefact is loaded without building
  the symbolic expressions at all (process start-up stays cheap for parallel workers).
* **Location.** ``nmpc/`` under the package's cache root (:mod:`winding_env.cache_paths`:
  ``$TETRAWINDING_CACHE``, else ``$XDG_CACHE_HOME/tetrawinding``, else ``~/.cache/tetrawinding``).
* **Integrity.** Each ``<name>_<key>.so`` has a ``.sha256`` sidecar with the digest of the
  shared object; a missing sidecar, a digest mismatch or a library that fails to load counts as
  corrupted and is rebuilt (with a warning).
* **Concurrency.** Builds take an exclusive ``fcntl`` lock on ``<name>_<key>.lock`` and write
  through a temporary file and ``os.replace``, so parallel workers never see half-written files.
* **Scope.** :func:`compiled_function` memoises per process: environments in one process share
  one loaded library and nothing is rebuilt per environment instance.

:func:`compiled_library` applies the same key, location, integrity and concurrency rules to a
shared object that is loaded some other way than ``ca.external`` (the IPOPT backend hands the
library of its NLP functions to ``ca.nlpsol``).

If no C compiler is found the uncompiled function is returned (same results, slower) and a
warning is logged.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import casadi as ca

from winding_env.cache_paths import cache_root

logger = logging.getLogger(__name__)


#: Compiler flags. No ``-march=native``: a cache directory may be shared between machines.
CFLAGS: tuple[str, ...] = ("-O2", "-fPIC", "-shared")

#: Artefact stem -> path of the shared object loaded by this process.
_LOADED: dict[str, str] = {}

_T = TypeVar("_T")


def cache_dir() -> Path:
    """Directory of the compiled artefacts (created on demand)."""
    return cache_root() / "nmpc"


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _generate(functions: list[ca.Function], name: str, workdir: Path) -> Path:
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for fun in functions:
        gen.add(fun)
    source = workdir / f"{name}.c"
    # CodeGenerator.generate writes into a directory given with a trailing separator.
    gen.generate(str(workdir) + os.sep)
    return source


def _artefact_ok(lib: Path) -> bool:
    sidecar = lib.with_suffix(".sha256")
    if not lib.is_file() or not sidecar.is_file():
        return False
    return sidecar.read_text().strip() == _sha256(lib)


def _compile(source: Path, lib: Path, cc: str) -> None:
    fd, tmp_name = tempfile.mkstemp(prefix=lib.stem + ".", suffix=".so.tmp", dir=lib.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        cmd = [cc, *CFLAGS, str(source), "-o", str(tmp), "-lm"]
        logger.info("compiling %s (%s)", lib.name, " ".join(cmd))
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        digest = _sha256(tmp)
        os.replace(tmp, lib)
        sidecar_tmp = lib.with_suffix(".sha256.tmp")
        sidecar_tmp.write_text(digest + "\n")
        os.replace(sidecar_tmp, lib.with_suffix(".sha256"))
    finally:
        tmp.unlink(missing_ok=True)


def source_fingerprint(*parts: bytes | str) -> bytes:
    """Bytes identifying a generated problem: the given parts plus CasADi's version and the platform."""
    digest = hashlib.sha256()
    for part in (*parts, ca.CasadiMeta.version(), platform.machine(), platform.system()):
        data = part.encode() if isinstance(part, str) else part
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.digest()


def compiled_function(
    build: Callable[[], list[ca.Function]], names: Sequence[str], name: str, fingerprint: bytes
) -> dict[str, ca.Function]:
    """Compiled CasADi functions from one shared object, loaded from the cache or built.

    Args:
        build: Returns the functions to compile (SX functions compile best); called only when
            the artefact has to be (re)built or no compiler exists.
        names: Names of the functions ``build`` returns.
        name: Stem of the artefact's file name.
        fingerprint: Everything the generated code depends on (see :func:`source_fingerprint`:
            the source files and data that define the problem and its options); a different
            fingerprint is a different artefact.

    Returns:
        ``{function name: function}``; the uncompiled functions when no compiler exists.
    """
    cc = _compiler()
    if cc is None:
        logger.warning("no C compiler found (set CC or install gcc): the NMPC runs uncompiled, about 20x slower")
        return {f.name(): f for f in build()}
    key = hashlib.sha256(fingerprint + " ".join([cc, *CFLAGS]).encode()).hexdigest()[:20]
    memo = f"{name}_{key}"
    if memo in _LOADED:
        return {n: ca.external(n, _LOADED[memo]) for n in names}
    directory = cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    lib = directory / f"{memo}.so"
    with (directory / f"{memo}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if lib.exists() and not _artefact_ok(lib):
                logger.warning("compiled artefact %s is corrupted (checksum mismatch): rebuilding", lib)
            loaded = None
            if _artefact_ok(lib):
                try:
                    loaded = {n: ca.external(n, str(lib)) for n in names}
                except RuntimeError as exc:
                    logger.warning("compiled artefact %s failed to load (%s): rebuilding", lib, exc)
            if loaded is None:
                with tempfile.TemporaryDirectory(prefix="tetrawinding-gen-") as work:
                    functions = build()
                    if sorted(f.name() for f in functions) != sorted(names):
                        raise ValueError(f"build() returned {[f.name() for f in functions]}, expected {list(names)}")
                    source = _generate(functions, name, Path(work))
                    _compile(source, lib, cc)
                loaded = {n: ca.external(n, str(lib)) for n in names}
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    _LOADED[memo] = str(lib)
    return loaded


def compiled_library(
    generate: Callable[[Path], Path], load: Callable[[str], _T], name: str, fingerprint: bytes
) -> _T | None:
    """A shared object compiled from generated C and cached on disk, handed to ``load``.

    The cache rules are those of :func:`compiled_function` (module docstring): the key hashes
    ``fingerprint`` and the compiler command, a corrupted artefact (checksum mismatch, or ``load``
    raising ``RuntimeError``) is rebuilt with a warning, builds hold a file lock and write
    atomically, and the artefact's path is memoised per process.

    Args:
        generate: Writes the C source into the directory it is given (a fresh temporary one) and
            returns the source's path; called only when the artefact has to be (re)built.
        load: Loads the shared object from its path (e.g. ``lambda lib: ca.nlpsol(..., lib, opts)``);
            raises ``RuntimeError`` if the library is unusable.
        name: Stem of the artefact's file name.
        fingerprint: Everything the generated code depends on (see :func:`source_fingerprint`).

    Returns:
        What ``load`` returns; ``None`` when no C compiler exists (a warning is logged and the caller
        uses its uncompiled functions).
    """
    cc = _compiler()
    if cc is None:
        logger.warning("no C compiler found (set CC or install gcc): %s runs uncompiled", name)
        return None
    key = hashlib.sha256(fingerprint + " ".join([cc, *CFLAGS]).encode()).hexdigest()[:20]
    memo = f"{name}_{key}"
    if memo in _LOADED:
        return load(_LOADED[memo])
    directory = cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    lib = directory / f"{memo}.so"
    with (directory / f"{memo}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if lib.exists() and not _artefact_ok(lib):
                logger.warning("compiled artefact %s is corrupted (checksum mismatch): rebuilding", lib)
            if _artefact_ok(lib):
                try:
                    loaded = load(str(lib))
                except RuntimeError as exc:
                    logger.warning("compiled artefact %s failed to load (%s): rebuilding", lib, exc)
                else:
                    _LOADED[memo] = str(lib)
                    return loaded
            with tempfile.TemporaryDirectory(prefix="tetrawinding-gen-") as work:
                _compile(generate(Path(work)), lib, cc)
            loaded = load(str(lib))
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    _LOADED[memo] = str(lib)
    return loaded


def clear_memo() -> None:
    """Forget the libraries loaded by this process (the next call re-checks the disk cache)."""
    _LOADED.clear()
