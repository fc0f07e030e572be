"""Errors of the command line that name what was wrong and what to do."""

from __future__ import annotations

import errno
import os

from fleet.common import cannot_write


def test_a_permission_error_says_which_user_must_be_able_to_write():
    exc = PermissionError(errno.EACCES, "Permission denied")
    msg = str(cannot_write("/runs/paper.mcap", exc))
    assert msg.startswith("cannot write '/runs/paper.mcap': Permission denied")
    assert f"uid {os.getuid()}, gid {os.getgid()}" in msg


def test_other_errors_say_only_what_failed():
    exc = IsADirectoryError(errno.EISDIR, "Is a directory")
    assert str(cannot_write("runs", exc)) == "cannot write 'runs': Is a directory"
