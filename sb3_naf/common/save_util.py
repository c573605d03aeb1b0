"""
Saving and loading model files: an atomic save (an interrupted save leaves the previous file intact) and a load
error that says what a file that is not a model archive is, and what to do with it.
"""

import io
import itertools
import os
import pathlib
import pickle
import pickletools
import warnings
import zipfile
from collections.abc import Callable

#: The first bytes of a pickle (protocol 2 and later): what ``save_replay_buffer`` writes.
_PICKLE_MAGIC = b"\x80"


def atomic_save(path: str | pathlib.Path, write: Callable[[io.BytesIO], None]) -> pathlib.Path:
    """
    Write an archive built in memory by ``write`` and move it into place with ``os.replace``, so that a failure
    (an unpicklable attribute, a full disk) leaves an existing file at ``path`` intact instead of truncated.

    The path is corrected as SB3's ``save_util.open_path`` does it, with its warnings: ``.zip`` is appended when the
    path has no suffix; where a folder has the archive's name, the archive goes to ``<path>_2`` (repeatedly);
    missing parent folders are created.

    :param path: where to save
    :param write: writes the whole archive into the buffer it is given (e.g. SB3's ``BaseAlgorithm.save``)
    :return: the path written
    """
    target = pathlib.Path(path)
    if target.suffix == "":
        target = pathlib.Path(f"{target}.zip")
    # SB3 saves beside a folder in the way; os.replace onto it would raise IsADirectoryError after the work
    while target.is_dir():
        warnings.warn(f"Path '{target}' is a folder. Will save instead to {target}_2")
        target = pathlib.Path(f"{target}_2")
    archive = io.BytesIO()
    write(archive)
    if not target.parent.exists():
        warnings.warn(f"Path '{target.parent}' does not exist. Will create it.")
        target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(archive.getvalue())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def _candidate(path: str | pathlib.Path) -> pathlib.Path | None:
    """The file SB3's ``load`` opens for ``path``: the path itself, else the path with ``.zip`` appended."""
    for candidate in (pathlib.Path(path), pathlib.Path(f"{path}.zip")):
        if candidate.is_file():
            return candidate
    return None


def check_model_archive(path: str | pathlib.Path | io.BufferedIOBase, algo_name: str) -> None:
    """
    Refuse, before SB3 opens it, a file that is not a readable model archive: empty, not a zip archive, a zip
    archive with a damaged member (a truncated download) or without SB3's ``data`` member. SB3 would raise "wasn't a
    zip-file" or "No data found in the saved file" for these, without saying what the file is.

    :param path: what was passed to ``load``; a missing file and a file object are left to SB3
    :param algo_name: the algorithm class's name, for the message
    :raise ValueError: with :func:`describe_unloadable`'s message
    """
    if isinstance(path, io.BufferedIOBase):
        return
    file = _candidate(path)
    if file is None:
        return  # SB3's FileNotFoundError
    try:
        with zipfile.ZipFile(file) as archive:
            damaged = archive.testzip()
            names = archive.namelist()
    except (zipfile.BadZipFile, EOFError, OSError) as error:
        raise ValueError(describe_unloadable(path, algo_name)) from error
    if damaged is not None or "data" not in names:
        problem = f"its member {damaged!r} is damaged" if damaged is not None else "it has no 'data' member"
        raise ValueError(
            f"{algo_name}.load: {file} is a zip archive but not a readable model saved with {algo_name}.save ({problem}: "
            "truncated, corrupt or another program's archive); save again, or download the file again"
        )


def describe_unloadable(path: str | pathlib.Path | io.BufferedIOBase, algo_name: str) -> str:
    """
    Why ``path`` cannot be loaded as a model, and what to do about it, for a file that is not a zip archive.

    :param path: what was passed to ``load``
    :param algo_name: the algorithm class's name, for the message
    :return: the message
    """
    if isinstance(path, io.BufferedIOBase):
        return (
            f"{algo_name}.load: the file object is not a zip archive written by {algo_name}.save (it is truncated, "
            "or another kind of file); open the model file in binary mode ('rb') and rewind it (seek(0)) before loading"
        )
    file = _candidate(path)
    if file is None:
        return f"{algo_name}.load: no file at {path}"
    size = file.stat().st_size
    with open(file, "rb") as handle:
        head = handle.read(4)
    if size == 0:
        what = "it is empty (a save that was interrupted before the archive was written, or an empty download)"
    elif head.startswith(b"PK"):
        what = f"it starts like a zip archive but cannot be read as one ({size} bytes: truncated or corrupt)"
    elif head.startswith(_PICKLE_MAGIC) and _is_pickle(file):
        what = (
            "it is a pickle, not a model archive: a replay buffer written by save_replay_buffer() is loaded into a "
            "model with model.load_replay_buffer(path)"
        )
    else:
        what = f"it is not a zip archive ({size} bytes starting with {head!r}): not a model file saved by SB3"
    return (
        f"{algo_name}.load: {file} is not a model saved with {algo_name}.save: {what}. Models are zip archives "
        "(policy weights, optimizer state, hyperparameters); save again, or download the file again"
    )


def _is_pickle(file: pathlib.Path) -> bool:
    """Whether the file's opening bytes decode as a pickle stream (checked without unpickling anything)."""
    with open(file, "rb") as handle:
        try:
            for _ in itertools.islice(pickletools.genops(handle), 8):
                pass
        except (ValueError, EOFError, pickle.UnpicklingError):
            return False
    return True


def is_not_a_zip_error(error: BaseException) -> bool:
    """Whether ``error`` is SB3's "wasn't a zip-file" error (its ``ValueError`` around ``zipfile.BadZipFile``)."""
    return isinstance(error, ValueError) and isinstance(error.__cause__, zipfile.BadZipFile)
