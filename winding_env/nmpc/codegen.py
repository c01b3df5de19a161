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
  A directory that cannot be written is replaced by a temporary one, with one warning
  (:func:`winding_env.cache_paths.usable_dir`).
* **Integrity.** Each ``<name>_<key>.so`` has a ``.sha256`` sidecar with the digest of the
  shared object; a missing sidecar, a digest mismatch (a truncated or altered library) or a
  library that fails to load counts as corrupted and is rebuilt (with a warning). The digest is
  checked before the library is opened: loading a truncated ELF file can kill the process
  (SIGBUS) instead of failing.
* **Concurrency.** Checking, loading and building an artefact happen under an exclusive
  ``fcntl`` lock on ``<name>_<key>.lock``, and builds write through a temporary file and
  ``os.replace``: of several processes asking for the same artefact at once, one compiles and the
  others wait and load its result; none sees a half-written file.
* **Pruning.** Every change of the sources is a new key and another shared object (about 0.8 MB
  for the RTI tracking NMPC). After building ``<name>_<key>.so``, :func:`prune_stale` looks at the
  other artefacts of the same ``name``: the :data:`KEEP_PER_STEM` most recently used ones (the new
  one included) are kept, and of the rest those not used for :data:`PRUNE_IDLE_S` are deleted
  (library, sidecar, lock), together with temporaries of crashed builds of that age. "Used" is
  the library's modification time, which every load from disk refreshes. An artefact is deleted
  only while its lock can be taken at once, so never while another process is checking or
  loading it; a process that loaded it before keeps its mapping (unlinking a mapped file is safe)
  and one that asks for it afterwards rebuilds it. Keeping several per name lets two checkouts
  with different sources share a cache root without deleting each other's artefacts.
* **Scope.** :func:`compiled_function` memoises per process: environments in one process share
  one loaded library and nothing is rebuilt per environment instance.

:func:`compiled_library` applies the same key, location, integrity and concurrency rules to a
shared object that is loaded some other way than ``ca.external`` (the IPOPT backend hands the
library of its NLP functions to ``ca.nlpsol``).

:func:`compiled_extension` builds a CPython extension from a C file of the package (the plant's physics steps,
the NMPC's unconstrained control step) under the same rules, against the running interpreter's headers.

If no C compiler is found the uncompiled function is returned (same results, slower) and a
warning is logged.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import platform
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import TypeVar

import casadi as ca

from winding_env.cache_paths import cache_root, exclusive_lock, usable_dir

logger = logging.getLogger(__name__)


#: Compiler flags. No ``-march=native``: a cache directory may be shared between machines.
CFLAGS: tuple[str, ...] = ("-O2", "-fPIC", "-shared")

#: Pruning (see the module doc): artefacts kept per name, the new one included ...
KEEP_PER_STEM = 3
#: ... and how long the others must have gone unused before they are deleted, s.
PRUNE_IDLE_S = 3600.0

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


def _compile(source: Path, lib: Path, cc: str, flags: Sequence[str] = ()) -> None:
    fd, tmp_name = tempfile.mkstemp(prefix=lib.stem + ".", suffix=".so.tmp", dir=lib.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        cmd = [cc, *CFLAGS, *flags, str(source), "-o", str(tmp), "-lm"]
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


def compiled_library(
    generate: Callable[[Path], Path], load: Callable[[str], _T], name: str, fingerprint: bytes,
    flags: Sequence[str] = (),
) -> _T | None:
    """A shared object compiled from generated C, cached on disk, handed to ``load``.

    The cache rules of the module docstring: the key hashes ``fingerprint`` and the compiler
    command; a corrupted artefact (checksum mismatch, or ``load`` raising ``RuntimeError``) is
    rebuilt with a warning; builds hold a file lock and write atomically; a load marks the artefact
    as used, a build prunes the stale artefacts of ``name``; the path is memoised per process.

    Args:
        generate: Writes the C source into the directory it is given (a fresh temporary one) and
            returns the source's path; called only when the artefact has to be (re)built.
        load: Loads the shared object from its path (e.g. ``lambda lib: ca.nlpsol(..., lib, opts)``);
            raises ``RuntimeError`` if the library is unusable.
        name: Stem of the artefact's file name.
        fingerprint: Everything the generated code depends on (see :func:`source_fingerprint`).
        flags: Compiler flags after :data:`CFLAGS` (e.g. an include directory); part of the key.

    Returns:
        What ``load`` returns; None when no C compiler exists (a warning is logged and the caller
        uses its uncompiled functions).
    """
    cc = _compiler()
    if cc is None:
        logger.warning("no C compiler found (set CC or install gcc): %s runs uncompiled (slower)", name)
        return None
    key = hashlib.sha256(fingerprint + " ".join([cc, *CFLAGS, *flags]).encode()).hexdigest()[:20]
    memo = f"{name}_{key}"
    if memo in _LOADED:
        try:
            return load(_LOADED[memo])
        except RuntimeError as exc:  # unloaded since and deleted from disk (pruned by another process)
            logger.warning("compiled artefact %s is gone (%s): checking the cache again", _LOADED.pop(memo), exc)
    directory = usable_dir(cache_dir())
    lib = directory / f"{memo}.so"
    built = False
    with exclusive_lock(directory / f"{memo}.lock"):
        if lib.exists() and not _artefact_ok(lib):
            logger.warning("compiled artefact %s is corrupted (checksum mismatch): rebuilding", lib)
        loaded: _T | None = None
        ok = False
        if _artefact_ok(lib):
            try:
                loaded, ok = load(str(lib)), True
            except RuntimeError as exc:
                logger.warning("compiled artefact %s failed to load (%s): rebuilding", lib, exc)
            else:
                _touch(lib)
        if not ok:
            with tempfile.TemporaryDirectory(prefix="tetrawinding-gen-") as work:
                _compile(generate(Path(work)), lib, cc, flags)
            loaded, built = load(str(lib)), True
    _LOADED[memo] = str(lib)
    if built:
        prune_stale(directory, name, keep=lib)
    return loaded


#: Compiler flags of :func:`compiled_extension` that keep the arithmetic IEEE-identical to Python's floats (after
#: :data:`CFLAGS`' ``-O2``): no fused multiply-add, no fast math.
EXACT_FLAGS: tuple[str, ...] = ("-ffp-contract=off", "-fno-fast-math")


def _load_extension(module: str, path: str) -> ModuleType:
    loader = importlib.machinery.ExtensionFileLoader(module, path)
    spec = importlib.util.spec_from_file_location(module, path, loader=loader)
    if spec is None:
        raise RuntimeError(f"cannot load the extension {path}")
    try:
        loaded = importlib.util.module_from_spec(spec)
        loader.exec_module(loaded)
    except ImportError as exc:
        raise RuntimeError(str(exc)) from exc
    return loaded


def compiled_extension(source: Path, module: str, what: str) -> ModuleType | None:
    """The CPython extension ``module`` (its ``PyInit_<module>``) built from the C file ``source``, or None.

    Built with :data:`EXACT_FLAGS` against the running interpreter's headers and cached like
    :func:`compiled_library` (keyed by the source, the interpreter and the compiler command). Without a compiler
    or the interpreter's headers, or if the build fails, None is returned with a warning naming ``what`` (e.g.
    "the plant's physics steps"): the caller runs its Python path (same results, slower). Callers memoise it.
    """
    include = sysconfig.get_paths().get("include")
    if not include or not (Path(include) / "Python.h").is_file():
        logger.warning("the Python headers (Python.h) are not installed: %s run in Python (same results, slower)",
                       what)
        return None
    fingerprint = source_fingerprint(source.read_bytes(), sys.version, str(sysconfig.get_config_var("EXT_SUFFIX")),
                                     include)

    def generate(work: Path) -> Path:
        target = work / source.name
        shutil.copyfile(source, target)
        return target

    try:
        loaded = compiled_library(generate, lambda path: _load_extension(module, path), module, fingerprint,
                                  flags=(*EXACT_FLAGS, f"-I{include}"))
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        detail = getattr(exc, "stderr", None) or exc
        logger.warning("could not build %s compiled (%s): they run in Python (same results, slower)", what,
                       str(detail).strip()[:500])
        return None
    return loaded  # None without a compiler: compiled_library warned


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

    def generate(work: Path) -> Path:
        functions = build()
        if sorted(f.name() for f in functions) != sorted(names):
            raise ValueError(f"build() returned {[f.name() for f in functions]}, expected {list(names)}")
        return _generate(functions, name, work)

    def load(lib: str) -> dict[str, ca.Function]:
        return {n: ca.external(n, lib) for n in names}

    loaded = compiled_library(generate, load, name, fingerprint)
    if loaded is None:
        return {f.name(): f for f in build()}
    return loaded


def _touch(lib: Path) -> None:
    """Mark ``lib`` as used now (its modification time is the use time :func:`prune_stale` reads)."""
    try:
        os.utime(lib)
    except OSError as exc:
        logger.debug("could not mark %s as used: %s", lib, exc)


def prune_stale(directory: Path, name: str, keep: Path, now: float | None = None) -> list[Path]:
    """Delete the stale artefacts of ``name`` in ``directory`` (the policy of the module doc).

    Args:
        directory: The artefact directory.
        name: The artefacts' name stem (``<name>_<key>.so``).
        keep: The artefact just built; never deleted.
        now: The current time (``time.time()`` if None), s since the epoch.

    Returns:
        The shared objects deleted.
    """
    now = time.time() if now is None else now
    artefact = re.compile(re.escape(name) + r"_[0-9a-f]{20}\.so")
    temporary = re.compile(re.escape(name) + r"_[0-9a-f]{20}\..*\.tmp")
    libs: list[tuple[float, Path]] = []
    removed: list[Path] = []
    try:
        paths = list(directory.iterdir())
    except OSError as exc:
        logger.warning("could not prune compiled artefacts in %s: %s", directory, exc)
        return removed
    for path in paths:
        try:
            mtime = path.stat().st_mtime
            if artefact.fullmatch(path.name) and path != keep:
                libs.append((mtime, path))
            elif temporary.fullmatch(path.name) and now - mtime >= PRUNE_IDLE_S:
                path.unlink()
        except FileNotFoundError:
            continue  # deleted meanwhile (another process pruning)
        except OSError as exc:
            logger.warning("could not prune %s: %s", path, exc)
    libs.sort(reverse=True)
    for _, lib in libs[max(KEEP_PER_STEM - 1, 0):]:
        with exclusive_lock(lib.with_suffix(".lock"), blocking=False) as held:
            try:
                # Read the use time again under the lock: a process may have loaded it since.
                if not held or now - lib.stat().st_mtime < PRUNE_IDLE_S:
                    continue
                for path in (lib, lib.with_suffix(".sha256"), lib.with_suffix(".lock")):
                    path.unlink(missing_ok=True)
            except FileNotFoundError:
                continue
            except OSError as exc:
                logger.warning("could not prune compiled artefact %s: %s", lib, exc)
                continue
        removed.append(lib)
    if removed:
        logger.info("pruned %d stale compiled artefact(s) of %s: %s", len(removed), name,
                    ", ".join(p.name for p in removed))
    return removed


def clear_memo() -> None:
    """Forget the libraries loaded by this process (the next call re-checks the disk cache)."""
    _LOADED.clear()
