"""The one exception hierarchy of irpo-data.

Every error a user can cause derives from :class:`IrpoError`; the CLI turns each into one line and
an exit code (``exit_code``), in one place (``irpo_cli.app``).
"""

from __future__ import annotations


class IrpoError(Exception):
    """Base of every error a user can cause. ``str(e)`` is one line that says what to do next."""

    exit_code = 1


class StoreNotFound(IrpoError):
    exit_code = 2


class NotFound(IrpoError):
    """A name, id or id prefix that names nothing in the store (or more than one thing)."""

    exit_code = 3


class VersionNotFound(NotFound):
    pass


class PolicyNotFound(NotFound):
    pass


class RunNotFound(NotFound):
    pass


class Ambiguous(NotFound):
    """An id prefix that more than one id starts with; the message lists them."""


class AmbiguousVersion(Ambiguous, VersionNotFound):
    pass


class AmbiguousPolicy(Ambiguous, PolicyNotFound):
    pass


class NameExists(IrpoError):
    exit_code = 4


class SchemaMismatch(IrpoError):
    exit_code = 5


class InvalidData(IrpoError):
    """Incoming data that the store refuses: NaN, lengths that differ, goals off the grid, …"""

    exit_code = 6


class UnknownTask(IrpoError):
    exit_code = 7


class StoreLocked(IrpoError):
    exit_code = 8


class SqlRefused(IrpoError):
    """A query or indicator expression that tries to leave the sandbox."""

    exit_code = 9


class IntegrityError(IrpoError):
    """A file of the store that does not match its manifest, or a store that ``gc`` refuses."""

    exit_code = 10


class Corrupted(IntegrityError):
    """A read found a file whose bytes are not the ones its manifest pins; nothing was returned.
    The message names the file and the versions that use it."""


class QueryLimitExceeded(IrpoError):
    """A query or indicator ran past its time or memory limit and was stopped."""

    exit_code = 11


class StorageError(IrpoError):
    """Object storage that cannot be used as asked: unreachable, refusing the credentials,
    unsafe for concurrent writers, or failing a request."""

    exit_code = 12


class StorageUnavailable(StorageError):
    """The storage's server cannot be reached (a wrong endpoint, a network down, a server that
    went away mid-command)."""


class StorageDenied(StorageError):
    """The storage refused the credentials, or there are none."""


class UnsafeStorage(StorageError):
    """A server that does not honour create-only puts: two writers could overwrite one name."""
