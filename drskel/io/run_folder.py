"""A run's output folder, written whole or not at all.

A run never writes into ``--out`` itself: :meth:`RunFolder.prepare` checks the folder and creates a fresh
staging folder beside it (``.<name>.staging-<pid>-<random>``, hidden); the run writes there and
:meth:`RunFolder.commit` moves it into place at the end, swapping it with the previous result in one
``renameat2(RENAME_EXCHANGE)`` where Linux has it (else two renames, between which ``--out`` is briefly
absent). So a run killed at any point, SIGKILL included, leaves ``--out`` as the previous complete result (or
absent); what it had written is a hidden staging folder, removed by the next run into the same place.

An interrupted fit (Ctrl-C, SIGTERM) keeps its checkpoint: :meth:`RunFolder.keep_partial` moves the staging
folder to ``<out>.partial`` (``run.json`` there says ``"complete": false``), and ``--out`` stays as it was.

Every complete folder holds ``run.json`` (:data:`MARKER`): the format, ``complete``, the command, the time.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import datetime
import errno
import json
import logging
import os
import re
import shutil
import signal
import sys
import tempfile
from pathlib import Path

from drskel.errors import InputError

log = logging.getLogger(__name__)

#: The file every run folder holds, written last.
MARKER = "run.json"
RUN_FORMAT = "drskel-run-1"
PARTIAL_SUFFIX = ".partial"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: The mode ``mkdir`` gives a folder (mkdtemp uses 0700).
_FOLDER_MODE = 0o777 & ~_umask()
_STAGING = re.compile(r"^\.(?P<name>.+)\.staging-(?P<pid>\d+)-[^/]+$")


def partial_path(out: str | Path) -> Path:
    """Where an interrupted run into ``out`` keeps its checkpoint: ``<out>.partial``."""
    out = Path(out)
    return out.with_name(out.name + PARTIAL_SUFFIX)


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM while the block runs (they are delivered after it), so a move completes."""
    held = {signal.SIGINT, signal.SIGTERM}
    try:
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    except (AttributeError, ValueError, OSError):  # not on the main thread's platform: run unshielded
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def interrupt_on_terminate() -> None:
    """Make SIGTERM raise :class:`KeyboardInterrupt` like Ctrl-C (the command lines call it first; the fit loop
    checkpoints on both), so that a terminated run removes its staging folder and exits like an interrupted one."""

    def handler(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, handler)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(a))


def _replace_folder(source: Path, target: Path) -> None:
    """Move the folder ``source`` onto ``target`` (absent or a folder); the old ``target`` is deleted."""
    if not target.exists():
        os.rename(source, target)
        return
    if _exchange(source, target):
        shutil.rmtree(source, ignore_errors=True)
        return
    old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.staging-{os.getpid()}-old"))
    os.rename(target, old / target.name)
    os.rename(source, target)
    shutil.rmtree(old, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(out: Path) -> None:
    """Delete the staging folders that killed runs into ``out`` left (their process is gone)."""
    with contextlib.suppress(OSError):
        for entry in out.parent.iterdir():
            match = _STAGING.match(entry.name)
            if match and match["name"] == out.name and entry.is_dir() and not _pid_alive(int(match["pid"])):
                log.info("removing %s, left by an interrupted run", entry)
                shutil.rmtree(entry, ignore_errors=True)


#: Files that together say a folder is a drskel result written before :data:`MARKER` existed.
LEGACY_RESULTS = ({"config.json", "field.npz"}, {"glyphs.json"}, {"skeleton.json", "skeleton_config.json"})
#: What drskel writes into a run folder: a folder holding only these (e.g. a field.npz saved from Python) is one.
OUTPUT_NAMES = {
    MARKER, "field.npz", "checkpoint.npz", "config.json", "skeleton_config.json", "losses.csv", "losses.png",
    "sheet.png", "skeleton.json", "skeleton.ply", "skeleton_curve.ply", "skeleton.obj", "skeleton.svg",
    "candidates.ply",
    "surface_samples.ply", "overlay.png", "glyphs.json", "slices", "previews", "renders",
}


def is_result(folder: Path) -> bool:
    """Whether ``folder`` is empty or a drskel result (its ``run.json``, the files of an older one, or only files
    drskel writes): a folder a run may replace as a whole."""
    names = {entry.name for entry in folder.iterdir()}
    if names <= OUTPUT_NAMES or any(group <= names for group in LEGACY_RESULTS):
        return True
    if MARKER in names:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            return json.loads((folder / MARKER).read_text()).get("format") == RUN_FORMAT
    return False


class RunFolder:
    """The staging folder of one run into ``out``; use :meth:`prepare`.

    Attributes
    ----------
    out : Path
        The final folder.
    path : Path
        Where the run writes (the staging folder).
    """

    def __init__(self, out: Path, path: Path):
        self.out, self.path = out, path
        self.state = "staging"  # then "committed", "partial" or "discarded"

    @property
    def done(self) -> bool:
        return self.state != "staging"

    def after_interrupt(self) -> str:
        """What an interrupted run left, for its last message (it discards the staging folder)."""
        self.discard()
        if self.state == "committed":
            return f"{self.out} was written completely first"
        if self.state == "partial":
            return f"the checkpoint is in {partial_path(self.out)}, {self.out} is unchanged"
        return f"nothing written, {self.out} unchanged"

    @classmethod
    def prepare(cls, out: str | Path, keep: bool = False, what: str = "--out") -> "RunFolder":
        """Check ``out`` and create the staging folder beside it; :class:`InputError` when it cannot be written.

        Parameters
        ----------
        out : path
            The run's output folder: new, empty, or a previous drskel result (replaced when the run ends).
        keep : bool
            Start from a copy of what ``out`` holds (a run that adds files to a result, e.g. the skeleton of a
            fitted field written beside it); else from an empty folder. Either way a folder holding anything but
            a drskel result is refused: it would be replaced whole.
        what : str
            The option named in messages.
        """
        out = Path(out).absolute()
        if out.is_symlink():
            out = out.resolve()  # the folder it names is replaced, not the link
        if out.exists() and not out.is_dir():
            raise InputError(f"{what} {out}: exists and is a file, not a folder; give a new folder or a previous result")
        if out.is_dir():
            try:
                foreign = not is_result(out)
            except OSError as error:
                raise InputError(f"{what} {out}: cannot read the folder ({error.strerror}); give another folder") from None
            if foreign:
                shown = ", ".join(sorted(entry.name for entry in out.iterdir())[:5])
                raise InputError(
                    f"{what} {out}: holds files that are not a drskel result ({shown}, ...); a run replaces its output "
                    "folder as a whole: give a new or empty folder"
                )
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            remove_stale_staging(out)
            path = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.staging-{os.getpid()}-"))
            os.chmod(path, _FOLDER_MODE)  # mkdtemp makes it 0700: give it the mode mkdir would
        except (FileExistsError, NotADirectoryError) as error:
            raise InputError(f"{what} {out}: {error.filename} is a file, not a folder; give another output folder") from None
        except OSError as error:
            raise InputError(
                f"{what} {out}: cannot create files in {out.parent} ({error.strerror}); give a folder you can write"
            ) from None
        folder = cls(out, path)
        if keep and out.is_dir():
            try:
                shutil.copytree(out, path, dirs_exist_ok=True, ignore=shutil.ignore_patterns(MARKER, "*.tmp"))
            except (OSError, shutil.Error) as error:
                folder.discard()
                raise InputError(f"{what} {out}: cannot copy what it holds ({error}); give another output folder") from None
        return folder

    def _mark(self, complete: bool, **info) -> None:
        from drskel.io.atomic import write_json

        write_json(self.path / MARKER, {"format": RUN_FORMAT, "complete": complete, "command": sys.argv,
                                        "finished": datetime.datetime.now().astimezone().isoformat(), **info})

    def commit(self, drop_partial: bool = False, **info) -> Path:
        """Write ``run.json`` and move the folder into place (replacing the previous result); returns ``out``.

        ``drop_partial``: also delete ``<out>.partial`` (the run resumed the fit kept there).
        """
        with signals_deferred():
            self._mark(True, **info)
            _replace_folder(self.path, self.out)
            self.state = "committed"
            if drop_partial:
                shutil.rmtree(partial_path(self.out), ignore_errors=True)
        log.debug("moved %s to %s", self.path, self.out)
        return self.out

    def keep_partial(self, **info) -> Path:
        """Move the folder of an interrupted run to ``<out>.partial`` (``out`` is left as it was); returns it."""
        target = partial_path(self.out)
        with signals_deferred():
            self._mark(False, **info)
            _replace_folder(self.path, target)
            self.state = "partial"
        return target

    def discard(self) -> None:
        """Delete the staging folder (``out`` is left as it was)."""
        if not self.done:
            shutil.rmtree(self.path, ignore_errors=True)
            self.state = "discarded"

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is not None:
            self.discard()
