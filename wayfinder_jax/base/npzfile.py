"""Reading `.npz` archives safely: every member's shape and dtype from its `.npy` header,
before anything is inflated.

    headers = npz_headers("map.npz")     # {"lo": ((481, 481, 2), dtype('float32')), ...}

`np.load` serves a member under its name with or without the `.npy` suffix, so every
member counts, whatever its name; a member that is not an `.npy` array is refused.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np


def npz_headers(file: str | Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape and dtype of every member of an `.npz` (keyed as `np.load` serves it: the name
    without `.npy`); ValueError naming a member that is not an `.npy` array."""
    headers = {}
    with zipfile.ZipFile(file) as archive:
        for info in archive.infolist():
            key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            with archive.open(info) as f:
                try:
                    version = np.lib.format.read_magic(f)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(f)
                except ValueError as err:
                    raise ValueError(f"{file}: member {info.filename!r} is not an .npy array "
                                     f"({err})") from err
            headers[key] = (tuple(int(v) for v in shape), dtype)
    return headers


def values(shape: tuple[int, ...]) -> int:
    """How many values an array of `shape` holds (no overflow for absurd headers)."""
    return int(np.prod(shape, dtype=np.float64))
