"""Checks every verb makes before its first output, and the output folder's lock.

Everything a run can know is wrong is found before anything is written: the case and its files
(:func:`mdh_core.io.case.load_case`), the options (CFC class against the frame rate, ISO-MME test
number), the meshes, the 2-D tracks against the images, the bodies' target layouts. The output
folder is checked and locked (:func:`output_folder`) so that two runs never mix their files in it.
"""

import contextlib
import errno
import fcntl
import os
from pathlib import Path

from mdh_core.errors import MdhInputError

#: The lock file in an output folder (``fcntl.flock``; the holder's PID is written in it).
LOCK_NAME = ".mdh.lock"


def check_out_path(out, option="--out"):
    """An output folder must be a folder or creatable: not an existing file, not below a file."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MdhInputError(f"{option} {out}: exists and is not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise MdhInputError(f"{option} {out}: lies below {parent}, which is a file, not a folder")
            break


def _lock(out, option):
    """Open and ``flock`` ``out/.mdh.lock``; returns its descriptor. The file is removed by its holder
    at the end, so a lock taken on a file already unlinked is retried on the new one."""
    from mdh_core.io.tables import output_mode

    path = out / LOCK_NAME
    for _ in range(100):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, output_mode())
        except OSError as exc:
            raise MdhInputError(f"{option} {out}: cannot write in this folder ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise MdhInputError(f"{option} {out}: another mdh process{f' (PID {holder})' if holder else ''} is "
                                f"writing into this folder; use another --out or wait for it") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # its holder removed it as we opened it: lock the new one
    raise MdhInputError(f"{option} {out}: cannot lock this folder (its lock file keeps changing)")


@contextlib.contextmanager
def output_folder(out, option="--out"):
    """Create (if needed) and lock the output folder ``out`` for the duration of the block.

    The lock is ``fcntl.flock`` on ``out/.mdh.lock`` (removed at the end; a killed holder's lock
    dies with it). Also removes the temporary files that earlier, killed runs left in ``out``
    (:func:`mdh_core.io.tables.remove_stale_temporaries`).

    Raises
    ------
    MdhInputError
        ``out`` is a file, lies below a file, cannot be created or written (read-only), or another
        mdh process holds its lock.
    """
    from mdh_core.io.tables import remove_stale_temporaries, write_error

    out = Path(out)
    check_out_path(out, option)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MdhInputError(f"{option} {out}: cannot create this folder ({exc.strerror or exc})") from None
    fd = _lock(out, option)
    try:
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as exc:
            raise write_error(out / LOCK_NAME, exc) from None
        remove_stale_temporaries(out)
        yield out
    finally:
        with contextlib.suppress(OSError):
            os.unlink(out / LOCK_NAME)
        os.close(fd)  # releases the lock


def check_cfc(cfc, fps, option="--cfc"):
    """The CFC class must be below the frame rate's Nyquist limit (checked before any output)."""
    if cfc is None:
        return
    from mdh_core.crashlab.cfc import cfc_coefficients

    try:
        cfc_coefficients(fps, cfc)
    except MdhInputError as exc:
        raise MdhInputError(f"{option} {cfc:g}: {exc}") from None


def check_isomme_test(test_number, option="--isomme"):
    """An ISO-MME test number is a folder name: letters, digits, ``-`` and ``_``."""
    import re

    if test_number is not None and not re.fullmatch(r"[A-Za-z0-9_-]+", str(test_number)):
        raise MdhInputError(f"{option} {test_number!r}: a test number may hold only letters, digits, - and _")


def check_meshes(case):
    """Load every body and object mesh once (the loader caches them for the distance stage), so that a
    broken mesh is reported before the first output."""
    from mdh_core.io.mesh import load_mesh_mm

    for body in case.bodies.values():
        if body.mesh is not None:
            load_mesh_mm(body.mesh, body.name)
    for name, spec in case.objects.items():
        load_mesh_mm(spec.mesh, name)


def check_tracks_in_images(case, tracks):
    """See :func:`mdh_core.io.case.check_tracks_in_images`."""
    from mdh_core.io.case import check_tracks_in_images as check

    check(case, tracks)


def check_bodies_solvable(case):
    """See :func:`mdh_core.io.case.check_bodies_solvable`."""
    from mdh_core.io.case import check_bodies_solvable as check

    check(case)


def check_solve_inputs(case, tracks):
    """The 2-D tracks near their images and every meshed body's targets off one line."""
    from mdh_core.io.case import check_bodies_solvable, check_tracks_in_images

    check_tracks_in_images(case, tracks)
    check_bodies_solvable(case)
