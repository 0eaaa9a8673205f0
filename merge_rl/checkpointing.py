"""Durable checkpoints: TorchRL's atomic ``Checkpoint`` plus fsync.

``torchrl.checkpoint.Checkpoint`` writes every checkpoint into a hidden staging folder and renames
it into place, so a crash leaves either the old or the new checkpoint, never half of one; but it
does not fsync, so after a power cut or kernel crash the renamed folder may hold files whose data
never reached the disk. :class:`DurableCheckpoint` flushes every staged file and folder before
the rename and the parent folder after it (the rename itself).
"""
from __future__ import annotations

import os
from pathlib import Path

from torchrl.checkpoint import Checkpoint


def fsync_path(path: Path) -> None:
    """fsync one file or folder (a folder's fsync makes its entries, e.g. a rename, durable)."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: Path) -> None:
    """fsync every file under ``root``, then every folder bottom-up, ``root`` last."""
    root = Path(root)
    if root.is_file():
        fsync_path(root)
        return
    for folder, _, files in os.walk(root, topdown=False):
        for name in files:
            fsync_path(Path(folder) / name)
        fsync_path(Path(folder))


class DurableCheckpoint(Checkpoint):
    """A ``Checkpoint`` whose saves are on disk when ``save`` returns (see the module docstring)."""

    @staticmethod
    def _publish_path(source: Path, destination: Path) -> None:
        fsync_tree(source)  # the staged checkpoint's data, before it becomes visible
        Checkpoint._publish_path(source, destination)
        fsync_path(destination.parent)  # the rename
