"""Who may put files into place: the run that holds a workspace's lock, and the units it started.

A stage holds the workspace's ``.lock`` (``flock``) for its whole run and writes a fresh run
token into it. Its units, wherever they run (in this process, a pool worker, a Ray task on
another node), carry that token as a :class:`Lease` and check it before they start a file
and again before they rename it into place. ``flock`` dies with the driver, but a unit does
not always die with it (a pool worker finishes its unit first; a Ray task on a running cluster
lives on until Ray reaps the dead job's workers). Such a unit keeps committing complete files
(what it writes is what the rerun would write) until a new run takes the lock; from then on it
stops at its next check, deletes what it had started and commits nothing more, so nothing
written after its driver is gone lands where the new run trusts it. What is left open is the
few microseconds between a check and the rename after it.
"""

from __future__ import annotations

import os
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, Sequence

from tapvla_convert.errors import WorkspaceError

_TAG = " run "  # the lock file's text ends with " run <token>"


class LeaseLost(WorkspaceError):
    """The run that started this unit no longer holds the workspace: another run took it over."""


@dataclass(frozen=True)
class Lease:
    """The right of one run to commit into the folder whose lock file is ``lock``."""

    lock: str
    token: str

    @staticmethod
    def new(lock: str) -> Lease:
        return Lease(lock, uuid.uuid4().hex)

    def stamp(self, holder: str) -> str:
        """The lock file's text for ``holder`` (stage, pid, host, time): it ends with the token."""
        return f"{holder}{_TAG}{self.token}"

    def check(self) -> None:
        try:
            with open(self.lock, "rb") as f:
                text = f.read(1000).decode(errors="replace").strip()
        except OSError as exc:
            text = f"unreadable: {exc.strerror}"
        if not text.endswith(f"{_TAG}{self.token}"):
            folder = os.path.dirname(self.lock)
            raise LeaseLost(f"the run that started this unit no longer holds {folder} (its lock now says: "
                            f"{text or 'nothing'}); the unit stops without committing more: the run holding the "
                            "folder redoes it")


_held: list[Lease] = []


@contextmanager
def holding(leases: Sequence[Lease]) -> Iterator[None]:
    """Check ``leases`` at every commit inside this block (this process only)."""
    _held.extend(leases)
    try:
        yield
    finally:
        for lease in leases:
            _held.remove(lease)


def held() -> tuple[Lease, ...]:
    """The leases this process checks now: what an executor gives the units it starts."""
    return tuple(_held)


def check_held() -> None:
    """Raise :class:`LeaseLost` when a run took over a folder this process commits into."""
    for lease in _held:
        lease.check()
