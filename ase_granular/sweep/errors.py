"""What goes wrong writing a store: :class:`StorageError` (the disk is full, a file-size
limit, an I/O error) and :class:`ReadOnlyStoreError` (no write access), and
:func:`_writing`, which turns what a write raises into one of them, naming the path.

A store's failure is never a task's: a task whose record or packing could not be
written is not recorded, and running the sweep again, with room, computes it.
"""
import contextlib
import errno
import os
import sqlite3

#: errno of a write refused for want of access (a read-only file, folder or file system)
READ_ONLY_ERRNOS = (errno.EACCES, errno.EPERM, errno.EROFS)
#: errno of a write the storage could not take, and what each means
STORAGE_ERRNOS = {
    errno.ENOSPC: "the disk is full (no space left on the device)",
    errno.EDQUOT: "the disk quota is exceeded",
    errno.EFBIG: "the file is too large (a file-size limit, or the file system's, is reached)",
    errno.EIO: "the storage failed (an input/output error)",
}


class StorageError(OSError):
    """A store, or a task's packing, could not be written: the disk is full (a quota, a
    file-size limit), or the storage failed (an I/O error).

    Not the task's failure: nothing is recorded for it, and running the sweep
    again with room computes it.  ``filename`` is the path that could not be
    written, ``strerror`` says why (one line, for the command line).
    """

    def __str__(self):
        return f"{self.strerror}: {self.filename}"


class ReadOnlyStoreError(StorageError, PermissionError):
    """A store that cannot be written here (a read-only file, folder or file system): a
    PermissionError naming the path.  Reading a store needs no write access, nor
    does a sweep that has nothing left to run."""


def _storage_error(code, why, path):
    if code in READ_ONLY_ERRNOS:
        return ReadOnlyStoreError(code, f"the store cannot be written here ({why}): a sweep "
                                        f"with tasks to run needs write access to it", path)
    return StorageError(code, f"the store cannot be written: {why}; what was not recorded is "
                              f"computed by the same sweep run again, with room", path)


#: SQLite's primary result codes (``sqlite_errorname`` up to its first ``_`` after
#: ``SQLITE_``) of a write the storage could not take: the errno it stands for, and why
_SQLITE_ERRORS = {
    "SQLITE_READONLY": (errno.EACCES, "attempt to write a readonly database"),
    "SQLITE_PERM": (errno.EACCES, "access permission denied"),
    "SQLITE_FULL": (errno.ENOSPC, "the disk is full (SQLite: database or disk is full)"),
    "SQLITE_IOERR": (errno.EIO, "the storage failed, or the disk is full (SQLite: disk I/O "
                                "error)"),
}
_SQLITE_MESSAGES = {"readonly": "SQLITE_READONLY", "disk is full": "SQLITE_FULL",
                    "disk I/O error": "SQLITE_IOERR"}   # Python 3.10 has no sqlite_errorname


def _sqlite_kind(error):
    name = getattr(error, "sqlite_errorname", None)
    if name is None:
        return next((kind for text, kind in _SQLITE_MESSAGES.items() if text in str(error)), None)
    return "_".join(name.split("_")[:2])


@contextlib.contextmanager
def _writing(path):
    """Inside the block, an OSError of no access or no room (see :data:`READ_ONLY_ERRNOS`,
    :data:`STORAGE_ERRNOS`), or SQLite's, becomes a :class:`ReadOnlyStoreError` or a
    :class:`StorageError` naming the file (the error's own, else ``path``); any other
    error passes unchanged (a missing file stays a FileNotFoundError)."""
    try:
        yield
    except StorageError:
        raise
    except OSError as error:
        if error.errno in READ_ONLY_ERRNOS or error.errno in STORAGE_ERRNOS:
            why = STORAGE_ERRNOS.get(error.errno) or error.strerror or os.strerror(error.errno)
            raise _storage_error(error.errno, why, error.filename or os.fspath(path)) from error
        raise
    except sqlite3.Error as error:
        kind = _sqlite_kind(error)
        if kind not in _SQLITE_ERRORS:
            raise
        code, why = _SQLITE_ERRORS[kind]
        raise _storage_error(code, why, os.fspath(path)) from error
