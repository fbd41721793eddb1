"""Running a program with a folder read-only, for any user (root writes through permission bits)."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest


def _tree_read_only(root: Path) -> None:
    for path in [root, *root.rglob("*")]:
        if not path.is_symlink():
            path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


_READ_ONLY_MOUNT = ('mount --bind "$UASIM_TEST_RO" "$UASIM_TEST_RO" && '
                    'mount -o remount,bind,ro "$UASIM_TEST_RO" "$UASIM_TEST_RO" || exit 97; exec "$@"')


def read_only_runner(folder: Path) -> tuple[list[str], str]:
    """A command prefix that runs a program with ``folder`` read-only, and how it does so.

    The program must find the folder in the environment variable ``UASIM_TEST_RO``.

    Preferred: a private mount namespace (util-linux ``unshare``) where it is a read-only bind mount,
    so writes fail with EROFS for any user, root included. Else, for a non-root user, ``chmod -R a-w``.
    """
    probe = ["unshare", "--user", "--map-root-user", "--mount", "true"]
    if shutil.which("unshare") and subprocess.run(probe, capture_output=True).returncode == 0:
        return ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", _READ_ONLY_MOUNT, "sh"], "mount"
    if os.geteuid() != 0:
        _tree_read_only(folder)
        return [], "chmod"
    pytest.skip("running as root without user namespaces: no way to make a folder read-only for this process")


