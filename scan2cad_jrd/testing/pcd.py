"""Write organised PCD files by hand (for tests of the readers), including binary_compressed (LZF literal runs).

Open3D only writes unorganised PCD, so the organised, NaN-holed files the readers must handle
are made here. An LZF stream made only of literal runs (control byte ``len - 1`` < 32, then
``len`` bytes) is valid LZF, which is all a binary_compressed body needs.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np


def _lzf_literals(data: bytes) -> bytes:
    out = bytearray()
    for i in range(0, len(data), 32):
        chunk = data[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def write_pcd(path: Path, points: np.ndarray, *, width: int, height: int, data: str = "binary_compressed",
              rgb: Optional[np.ndarray] = None, label: Optional[np.ndarray] = None) -> Path:
    """points (W*H, 3) float32 (NaN allowed); rgb (W*H, 3) uint8; label (W*H,) uint32.

    data : "ascii", "binary" or "binary_compressed". Writes ``path`` directly (test inputs, not atomic).
    """
    pts = np.asarray(points, np.float32)
    n = width * height
    if pts.shape != (n, 3):
        raise ValueError(f"points must have shape ({n}, 3) for a {width}x{height} cloud, got {pts.shape}")
    fields, sizes, types = ["x", "y", "z"], [4, 4, 4], ["F", "F", "F"]
    cols = [pts[:, 0], pts[:, 1], pts[:, 2]]
    if rgb is not None:
        c = np.asarray(rgb, np.uint32)
        packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2] | np.uint32(0xFF000000)
        fields.append("rgba")
        sizes.append(4)
        types.append("U")
        cols.append(packed.astype(np.uint32))
    if label is not None:
        fields.append("label")
        sizes.append(4)
        types.append("U")
        cols.append(np.asarray(label, np.uint32))
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join('1' for _ in fields)}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\nDATA {data}\n"
    ).encode("ascii")
    if data == "ascii":
        rows = []
        for i in range(n):
            vals = [repr(float(c[i])) if c.dtype.kind == "f" else str(int(c[i])) for c in cols]
            rows.append(" ".join("nan" if v == "nan" else v for v in vals))
        body = ("\n".join(rows) + "\n").encode("ascii")
    elif data == "binary":
        rec = np.empty(n, dtype=[(f, "<f4" if t == "F" else "<u4") for f, t in zip(fields, types)])
        for f, c in zip(fields, cols):
            rec[f] = c
        body = rec.tobytes()
    else:
        raw = b"".join(np.ascontiguousarray(c).astype("<f4" if c.dtype.kind == "f" else "<u4").tobytes() for c in cols)
        comp = _lzf_literals(raw)
        body = np.uint32(len(comp)).tobytes() + np.uint32(len(raw)).tobytes() + comp
    path.write_bytes(header + body)
    return path
