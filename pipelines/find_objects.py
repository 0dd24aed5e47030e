"""Find the objects in one scan with the front-end alone (no model): denoise, floor/walls, instances,
canonical frame, through ``scan2cad_jrd.frontend.process_scan``.

    python pipelines/find_objects.py [SCAN]

SCAN is any point-cloud or mesh file the toolkit reads (.ply, .pcd, .xyz, .npz, .obj, ...); without
one, a generated room (3 furniture pieces, 4 views of a virtual depth sensor) is used. Prints one line
per object: its points, its centre and size in the scan frame.
"""
from __future__ import annotations

import sys

from scan2cad_jrd.demo import synthetic_room_scan
from scan2cad_jrd.frontend import FrontendConfig, process_scan
from scan2cad_jrd.io.points import read_scan


def main(argv: list) -> int:
    cloud = read_scan(argv[0]) if argv else synthetic_room_scan(seed=0).cloud
    result = process_scan(cloud, FrontendConfig())
    print(f"{cloud.source_file}: {len(cloud)} points, support '{result.support.support_kind}', "
          f"{len(result.objects)} object(s)")
    for i, obj in enumerate(result.objects):
        pts = cloud.points[obj.instance_index]
        lo, hi = pts.min(0), pts.max(0)
        centre = [round(float(c), 3) for c in (lo + hi) / 2]
        size = [round(float(d), 3) for d in hi - lo]
        print(f"object {i}: {len(pts)} points, centre {centre}, size {size}")
    for w in result.warnings:
        print(f"warning: {w}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
