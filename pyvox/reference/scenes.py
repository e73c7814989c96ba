"""Synthetic scenes for the tracer's tests and benchmarks (until the voxelizers land).

:func:`blob` is the fixed 64^3 SGGX blob of the render benchmark; :func:`average_pyramid`
builds LoD levels by plain 2x2x2 averaging (one lobe: the mean matrix; coverage by the
projection rule of DESIGN §5), enough to exercise the tracer's level selection. The real
LoD builder (pyvox.build_lod) produces the same LodPyramid class.
"""
import numpy as np

from .. import sggx
from ..volume import LodLevel, LodPyramid, SparseVolume


def blob(n=64, coverage=0.5, roughness=0.3, orientation="normals", voxel_size=None, origin=(0.0, 0.0, 0.0)):
    """A ball of radius 0.45 n voxels: SGGX lobes from the radial direction, Gaussian coverage.

    Coverage per axis is ``coverage * exp(-(r/R)^2) * (1, 0.7, 0.85)`` (so the directional
    and isotropic density modes differ); materials are 0 for x < n/2, else 1. With
    ``orientation="normals"`` the lobe is surface-like about the radial normal, with
    "tangents" fiber tangents circle the y axis (a ball of yarn).

    Returns
    -------
    SparseVolume, box [origin, origin + 1]^3 (voxel size 1/n unless given)
    """
    h = 1.0 / n if voxel_size is None else voxel_size
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    p = g + 0.5 - n / 2.0
    r = np.linalg.norm(p, axis=1)
    R = 0.45 * n
    keep = r < R
    g, p, r = g[keep], p[keep], r[keep]
    radial = p / np.maximum(r, 1e-9)[:, None]
    if orientation == "normals":
        S = sggx.from_normal(radial, roughness)
    else:
        t = np.cross(radial, [0.0, 1.0, 0.0])
        t = np.where(np.linalg.norm(t, axis=1, keepdims=True) > 1e-6, t, [1.0, 0.0, 0.0])
        S = sggx.from_normal(t, roughness)  # a tangent lobe is sharp along the tangent
    cov = coverage * np.exp(-(r / R) ** 2)[:, None] * np.array([1.0, 0.7, 0.85])
    material = (g[:, 0] >= n // 2).astype(np.uint32)
    return SparseVolume(g, S, np.clip(cov, 0, 1), material=material, voxel_size=h, origin=origin,
                        dims=(n, n, n), orientation=orientation)


def _coarsen(level):
    """One 2x2x2-averaged level above ``level``."""
    c = level.coords.astype(np.int64)
    parent = c // 2
    dims = (level.dims + 1) // 2
    key = parent[:, 0] + dims[0] * (parent[:, 1] + dims[1] * parent[:, 2])
    uk, inv = np.unique(key, return_inverse=True)
    inv = inv.ravel()
    m = uk.size
    coords = np.stack([uk % dims[0], (uk // dims[0]) % dims[1], uk // (dims[0] * dims[1])], 1).astype(np.int32)
    # coverage along axis a: mean over the parent's 4 columns of 1 - prod(1 - c) (missing children: c = 0)
    child = c % 2
    cov = np.zeros((m, 3))
    for a in range(3):
        others = [b for b in range(3) if b != a]
        col = child[:, others[0]] + 2 * child[:, others[1]]
        keep = np.ones((m, 4))
        np.multiply.at(keep, (inv, col), 1.0 - level.coverage[:, a].astype(np.float64))
        cov[:, a] = (1.0 - keep).mean(axis=1)
    w = level.weights.astype(np.float64)
    M = np.zeros((m, 6))
    np.add.at(M, inv, (level.lobes * w[:, :, None]).sum(axis=1))
    M /= np.maximum(np.linalg.eigvalsh(sggx.to_matrix(M))[:, -1:], 1e-30)
    material = np.zeros(m, np.uint32)
    np.maximum.at(material, inv, level.material)
    return LodLevel(coords, M[:, None, :], np.ones((m, 1)), cov, material=material,
                    voxel_size=2 * level.voxel_size, origin=level.origin, dims=dims)


def average_pyramid(volume, levels=3):
    """LodPyramid of ``levels`` levels: ``volume`` and its successive 2x2x2 averages."""
    out = [volume]
    for _ in range(levels - 1):
        out.append(_coarsen(out[-1]))
    return LodPyramid(out, {"method": "average (reference.scenes)"})
