"""Output files of an export: names checked before anything is computed, writes atomic.

Every output is first written in full to a hidden temporary file in its own folder; only
when all of them are complete are they renamed into place (a rename within one folder is
atomic), so a failed export leaves neither a partial file nor a stray temporary one.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from ..errors import InputError


def output_path(name: str, option: str, suffixes: Sequence[str], plan_file: str | Path) -> Path:
    """``name`` checked: one of ``suffixes`` (any case), an existing folder, not the plan itself."""
    path = Path(name)
    if not any(path.name.lower().endswith(s) and len(path.name) > len(s) for s in suffixes):
        raise InputError(str(path), option, f"the file name must end in {' or '.join(suffixes)}")
    folder = path.parent
    if not folder.is_dir():
        raise InputError(str(path), option, f"the output folder {str(folder)!r} does not exist")
    if path.is_dir():
        raise InputError(str(path), option, "is a folder")
    plan = Path(plan_file)
    if path.exists() and plan.exists() and path.resolve() == plan.resolve():
        raise InputError(str(path), option, "would overwrite the plan file it is exported from")
    return path


def write_all(outputs: Sequence[tuple[Path, str | bytes]]) -> None:
    """Write every (path, content) atomically: all temporaries first, then all renames."""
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
