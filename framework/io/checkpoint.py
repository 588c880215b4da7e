"""checkpoint.npz: everything a run needs to continue exactly where it stopped."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .files import to_jsonable

NAME = "checkpoint.npz"


def save_checkpoint(directory: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write arrays and JSON metadata through a temporary file and a rename."""
    path = Path(directory) / NAME
    tmp = path.with_name("checkpoint.tmp.npz")
    np.savez(tmp, __meta__=np.array(json.dumps(to_jsonable(meta))), **arrays)
    os.replace(tmp, path)


def load_checkpoint(directory: Path) -> tuple[dict[str, np.ndarray], dict] | None:
    path = Path(directory) / NAME
    if not path.exists():
        return None
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "__meta__"}
        meta = json.loads(str(data["__meta__"]))
    return arrays, meta
