"""FLIP on flat (constant-colour) images, transcribed from Andersson et al. 2020 in plain numpy.

On a constant image FLIP's spatial filters (normalised, clamp-to-edge) leave every pixel
as it is and its feature (edge / point) detectors find nothing, so the error of every pixel
is the colour term alone:

1. sRGB -> linear RGB -> XYZ -> YCxCz (relative to the white of linear RGB (1, 1, 1));
   the contrast-sensitivity filtering is the identity here; back to linear RGB, clamped
   to [0, 1];
2. linear RGB -> CIELAB, with the Hunt adjustment ``a, b *= L / 100``;
3. HyAB distance ``|dL| + sqrt(da^2 + db^2)``, raised to ``q_c = 0.7``;
4. remapped with ``p_c = 0.4``, ``p_t = 0.95`` against ``c_max``, the distance between
   Hunt-adjusted green and blue: linear up to ``p_c c_max`` (reaching ``p_t``), then
   linear to 1 at ``c_max``.

This is the "known value" the tests hold :func:`pyvox.metrics.flip` to.
"""
import numpy as np

_RGB2XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                     [0.2126729, 0.7151522, 0.0721750],
                     [0.0193339, 0.1191920, 0.9503041]])
_WHITE = _RGB2XYZ.sum(axis=1)
QC, PC, PT = 0.7, 0.4, 0.95
_DELTA = 6.0 / 29.0


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _ycxcz(lin):
    x, y, z = (_RGB2XYZ @ lin) / _WHITE
    return np.array([116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - z)])


def _ycxcz_to_linear(v):
    y = (v[0] + 16.0) / 116.0
    x = v[1] / 500.0 + y
    z = y - v[2] / 200.0
    return np.linalg.solve(_RGB2XYZ, np.array([x, y, z]) * _WHITE)


def _lab_hunt(lin):
    t = (_RGB2XYZ @ lin) / _WHITE
    f = np.where(t > _DELTA ** 3, np.cbrt(t), t / (3 * _DELTA ** 2) + 4.0 / 29.0)
    L = 116.0 * f[1] - 16.0
    a, b = 500.0 * (f[0] - f[1]), 200.0 * (f[1] - f[2])
    return np.array([L, 0.01 * L * a, 0.01 * L * b])


def _hyab(p, q):
    return abs(p[0] - q[0]) + np.hypot(p[1] - q[1], p[2] - q[2])


def flat_flip(ref_srgb, test_srgb):
    """FLIP of two constant images of sRGB colours ``ref_srgb``, ``test_srgb`` (3 floats in [0, 1])."""
    lab = []
    for c in (ref_srgb, test_srgb):
        lin = np.clip(_ycxcz_to_linear(_ycxcz(srgb_to_linear(c))), 0.0, 1.0)
        lab.append(_lab_hunt(lin))
    cmax = _hyab(_lab_hunt(np.array([0.0, 1.0, 0.0])), _lab_hunt(np.array([0.0, 0.0, 1.0]))) ** QC
    d = _hyab(lab[0], lab[1]) ** QC
    if d < PC * cmax:
        return float(PT / (PC * cmax) * d)
    return float(PT + (d - PC * cmax) / (cmax - PC * cmax) * (1.0 - PT))
