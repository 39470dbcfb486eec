"""Leaderboard files on disk, written whole or not at all.

A result is written to a temporary file in its folder, flushed to disk, and then given its name in
one step, so a process killed at any moment (a server under ``SIGKILL``, a full disk) leaves either
no result or the complete one, never a part. A result is never replaced: its name is taken by a hard
link, which fails where the name exists.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

# A file being written ends in this until it is complete; one left behind was cut short (a killed process).
PARTIAL_SUFFIX = ".partial"


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)  # the new name itself survives a crash, not only the file's bytes
    finally:
        os.close(fd)


def write_atomic(path: str | Path, text: str, replace: bool = False) -> Path:
    """Write a text file whole or not at all: a temporary file in the same folder, fsync, then one rename.

    A process killed at any point leaves either no file at ``path`` (or the old one) or the complete
    new one, never a part; at most a ``.<name>.*.partial`` file stays behind, which
    :func:`remove_partial_writes` clears. Without ``replace`` the final step is a hard link, which,
    unlike a rename, fails when ``path`` exists, so two writers can never both succeed.

    Args:
        path: File to write; its folder is created if missing.
        text: Its content.
        replace: Replace an existing file (a derived file such as the Markdown table).

    Returns:
        ``path``.

    Raises:
        FileExistsError: If ``path`` exists (also when it appears while writing) and ``replace`` is False.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=PARTIAL_SUFFIX)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes the file private; results and tables are for reading
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    _fsync_directory(path.parent)
    return path


def remove_partial_writes(directory: str | Path) -> list[Path]:
    """Delete the temporary files of writes cut short in ``directory`` (see :func:`write_atomic`).

    Returns:
        The files removed.
    """
    removed = []
    for path in Path(directory).glob(f".*{PARTIAL_SUFFIX}"):
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def read_json_files(results_dir: str | Path) -> list[tuple[Path, object]]:
    """Every ``*.json`` file of a results folder, parsed, in name order (whatever its format).

    Raises:
        FileNotFoundError: If the folder does not exist.
        ValueError: If a file is not valid JSON, naming it.
    """
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise FileNotFoundError(f"results directory {results_dir} not found")
    parsed = []
    for path in sorted(results_dir.glob("*.json")):
        try:
            parsed.append((path, json.loads(path.read_text())))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path} is not valid JSON: {err}") from err
    return parsed


def write_result(result: dict, out: str | Path) -> Path:
    """Write a result JSON atomically (:func:`write_atomic`); an existing file is never replaced.

    Raises:
        FileExistsError: If ``out`` exists (also when it appears while writing).
    """
    out = Path(out)
    text = json.dumps(result, indent=2, allow_nan=False)
    try:
        return write_atomic(out, text + "\n")
    except FileExistsError:
        raise FileExistsError(f"result file {out} already exists; choose another --out") from None
