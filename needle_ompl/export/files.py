"""Output files of an export: names checked before anything is computed, writes atomic.

Every output is first written in full to a hidden temporary file in its own folder (created,
with its parents, when missing); only when all of them are complete are they renamed into place
(a rename within one folder is atomic), so a failed export leaves neither a partial file nor a
stray temporary one, nor a folder it created.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

from ..errors import InputError
from ..validate import created_folder, output_folder


def output_path(name: str, option: str, suffixes: Sequence[str], plan_file: str | Path,
                *more_plans: str | Path) -> Path:
    """``name`` checked: one of ``suffixes`` (any case), in a folder that exists or can be
    created, not one of the plan files."""
    path = Path(name)
    if not any(path.name.lower().endswith(s) and len(path.name) > len(s) for s in suffixes):
        raise InputError(str(path), option, f"the file name must end in {' or '.join(suffixes)}")
    output_folder(path.parent, option)
    if path.is_dir():
        raise InputError(str(path), option, "is a folder")
    for plan in map(Path, (plan_file, *more_plans)):
        if path.exists() and plan.exists() and path.resolve() == plan.resolve():
            raise InputError(str(path), option, "would overwrite the plan file it is exported from")
    return path


def write_all(outputs: Sequence[tuple[Path, str | bytes]]) -> None:
    """Write every (path, content) atomically: all temporaries first, then all renames."""
    with ExitStack() as folders:
        for folder in dict.fromkeys(path.parent for path, _ in outputs):
            folders.enter_context(created_folder(folder, str(folder)))
        _write_all(outputs)


def _write_all(outputs: Sequence[tuple[Path, str | bytes]]) -> None:
    staged: list[tuple[str, Path]] = []
    current = outputs[0][0] if outputs else Path()
    try:
        for path, content in outputs:
            current = path
            tmp = str(path.with_name(f".{path.name}.{os.getpid()}.tmp"))
            staged.append((tmp, path))
            data = content.encode() if isinstance(content, str) else content
            with open(tmp, "wb") as fh:
                fh.write(data)
        for tmp, path in staged:
            current = path
            os.replace(tmp, path)
    except OSError as exc:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)
        raise InputError(str(current), "", f"cannot write: {exc.strerror or exc}") from None
