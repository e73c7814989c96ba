"""Recall of point sampling against the exact triangle/voxel overlap set.

For each mesh and sampling rate: count recall (found voxels / exact overlap voxels) and
area recall (surface area inside the found voxels / total, triangles clipped to voxel
boxes by the numpy reference). ``conservative=True`` adds the rest.

    python benchmarks/bench_recall_mesh.py [--json PATH]
"""
import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
CASES = [("meshes/spot.obj", 128), ("meshes/fandisk.obj", 128), ("meshes/stanford-bunny.obj", 256),
         ("plants/polyhaven_potted_plant_01.glb", 256)]
RATES = (0.25, 0.5, 1.0, 2.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "recall_mesh.json"))
    a = ap.parse_args(argv)
    if not os.path.isdir(DATA):
        print("shared data not found at %s" % DATA)
        return 1
    import pyvox
    from pyvox.mesh import Mesh
    from pyvox.reference import voxelize as rv
    from pyvox.volume import linear_index
    from pyvox.voxelize import Grid, MeshNodes
    rows = []
    print("mesh | res | exact voxels | " + " | ".join("r=%g count / area" % r for r in RATES))
    for name, R in CASES:
        mesh = Mesh.load(os.path.join(DATA, name))
        k = MeshNodes([mesh], "normals")
        g = Grid(k.bbox(), R, 64)
        tri, _ = k._assemble(g, 0, mesh.n_materials)
        keys, pairs = rv.overlap_voxels(tri, g.dims)
        X, Y = int(g.dims[0]), int(g.dims[1])
        cell = np.stack([pairs[:, 1] % X, pairs[:, 1] // X % Y, pairs[:, 1] // (X * Y)], 1).astype(float)
        area = rv.clipped_area(tri[pairs[:, 0]], cell, cell + 1.0)
        row = {"mesh": os.path.basename(name), "resolution": R, "exact_voxels": int(len(keys)), "rates": {}}
        for rate in RATES:
            v = pyvox.voxelize(mesh, resolution=R, sampling_rate=rate, progress=False)
            kv = linear_index(v.coords, g.dims)
            inside = np.isin(pairs[:, 1], kv)
            row["rates"][str(rate)] = {"count_recall": len(kv) / len(keys),
                                       "area_recall": float(area[inside].sum() / area.sum())}
        rows.append(row)
        print("%s | %d | %d | %s" % (row["mesh"], R, len(keys), " | ".join(
            "%.3f / %.5f" % (row["rates"][str(r)]["count_recall"], row["rates"][str(r)]["area_recall"]) for r in RATES)))
        sys.stdout.flush()
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, {"rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
