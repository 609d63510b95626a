"""What every command line shares: a user error is one line on stderr and exit code 2, never a traceback.

    if __name__ == "__main__":
        raise SystemExit(run_cli(main))
"""
from __future__ import annotations

import sys

__all__ = ["USER_ERRORS", "run_cli", "check_output_file", "check_not_replacing"]

# Library code raises these for bad input (a wrong value, a missing file or folder); anything else is a bug
# and keeps its traceback.
USER_ERRORS = (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError)


def run_cli(main, argv=None) -> int:
    """``main(argv)`` with user errors turned into ``error: ...`` and exit code 2 (130 on Ctrl-C)."""
    try:
        code = main(argv)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


def check_output_file(path, option: str) -> None:
    """Before the work, not after it: ``path`` (given as ``option``) can be written as a file, i.e. it is not a
    folder and its folder exists; a ValueError saying which otherwise.  None passes."""
    if path is None:
        return
    from pathlib import Path  # noqa: PLC0415

    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {p} is a folder; name a file")
    if not p.parent.is_dir():
        raise ValueError(f"{option} {p}: the folder {p.parent} does not exist; make it first or name another file")


def check_not_replacing(path, overwrite: bool) -> None:
    """Before the work: an earlier run's result at ``path`` is kept unless ``overwrite`` (--overwrite) asks to replace
    it; a FileExistsError saying so otherwise.  None passes."""
    if path is None or overwrite:
        return
    from pathlib import Path  # noqa: PLC0415

    if Path(path).exists():
        raise FileExistsError(f"{path} exists, an earlier run's result; pass --overwrite to replace it, or write "
                              "elsewhere")
