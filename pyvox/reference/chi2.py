"""Chi-square goodness-of-fit of a direction sampler against its density on the sphere.

The recipe of Mitsuba's ``ChiSquareTest``: bin samples over the sphere, integrate the
density over every bin numerically for the expected counts, pool bins expecting fewer
than 5 samples, and compare with Pearson's statistic. Two changes make it work for the
very sharp SGGX lobes (roughness 0.01 puts the whole lobe inside 1e-4 sr):

- bins are cells of ``(cos theta, phi)`` (``d omega = d cos(theta) d phi``, so the
  integral needs no Jacobian) about a frame whose pole is the principal axis of a pilot
  sample, and the cell edges are the pilot's quantiles, so every bin holds a similar
  mass whatever the lobe's width. The pilot must be independent of the tested samples
  (another seed): given the edges the test is then exact;
- each cell's integral is adaptive: Gauss-Legendre on the cell and on its four quarters,
  quarters refined until the two agree.
A sample in a cell whose integral is zero (outside the support) fails the test outright.
"""
import numpy as np

__all__ = ["frame_from", "to_local", "integrate_cells", "chi2_test", "Chi2Result"]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


def frame_from(pilot):
    """Rotation (3, 3) whose rows are an orthonormal frame with row 2 the principal axis.

    Parameters
    ----------
    pilot : (n, 3) float, directions

    Returns
    -------
    (3, 3) float64, rows ``(x, y, z)``
    """
    d = np.asarray(pilot, dtype=np.float64)
    _, V = np.linalg.eigh(d.T @ d)
    R = V[:, ::-1].T.copy()  # rows: largest, middle, smallest
    R = np.stack([R[1], R[2], R[0]])
    if np.linalg.det(R) < 0:
        R[0] = -R[0]
    return R


def to_local(d, R):
    """``(cos theta, phi)`` of directions ``d`` (n, 3) in frame ``R``; phi in [-pi, pi]."""
    loc = np.asarray(d, dtype=np.float64) @ R.T
    loc /= np.linalg.norm(loc, axis=-1, keepdims=True)
    return np.clip(loc[:, 2], -1.0, 1.0), np.arctan2(loc[:, 1], loc[:, 0])


def _from_local(z, phi, R):
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    loc = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
    return loc @ R


def _gl(pdf, R, z0, z1, p0, p1):
    """6x6 Gauss-Legendre integral of pdf over each cell; arrays of shape (c,)."""
    hz, hp = 0.5 * (z1 - z0), 0.5 * (p1 - p0)
    z = (0.5 * (z0 + z1))[:, None, None] + hz[:, None, None] * _GL_X[None, :, None]
    p = (0.5 * (p0 + p1))[:, None, None] + hp[:, None, None] * _GL_X[None, None, :]
    z, p = np.broadcast_arrays(z, p)
    f = np.asarray(pdf(_from_local(z.ravel(), p.ravel(), R)), dtype=np.float64).reshape(z.shape)
    return np.einsum("cij,i,j->c", f, _GL_W, _GL_W) * hz * hp


def integrate_cells(pdf, R, z0, z1, p0, p1, rtol=1e-5, max_depth=8):
    """Adaptive integral of ``pdf`` over the cells ``[z0, z1] x [p0, p1]`` of ``(cos theta, phi)``.

    Parameters
    ----------
    pdf : callable, (k, 3) float64 directions -> (k,) density per steradian
    R : (3, 3) frame, rows x, y, z
    z0, z1, p0, p1 : (c,) float64 cell bounds
    rtol : float, accepted disagreement between a cell's rule and its quarters', relative
        to the mean cell integral
    max_depth : int, most quarterings of one cell

    Returns
    -------
    (c,) float64
    """
    z0, z1, p0, p1 = (np.asarray(a, dtype=np.float64).ravel() for a in (z0, z1, p0, p1))
    out = np.zeros(z0.size)
    owner = np.arange(z0.size)
    coarse = _gl(pdf, R, z0, z1, p0, p1)
    scale = max(np.sum(np.abs(coarse)) / z0.size, 1e-300)
    for depth in range(max_depth + 1):
        zm, pm = 0.5 * (z0 + z1), 0.5 * (p0 + p1)
        cz0 = np.concatenate([z0, z0, zm, zm]); cz1 = np.concatenate([zm, zm, z1, z1])
        cp0 = np.concatenate([p0, pm, p0, pm]); cp1 = np.concatenate([pm, p1, pm, p1])
        fine_parts = _gl(pdf, R, cz0, cz1, cp0, cp1)
        fine = fine_parts.reshape(4, -1).sum(0)
        done = (np.abs(fine - coarse) <= rtol * scale) | (depth == max_depth)
        np.add.at(out, owner[done], fine[done])
        keep = ~done
        if not np.any(keep):
            break
        k4 = np.tile(keep, 4)
        owner = np.tile(owner[keep], 4)
        z0, z1, p0, p1 = cz0[k4], cz1[k4], cp0[k4], cp1[k4]
        coarse = fine_parts[k4]
    return out


class Chi2Result:
    """Outcome of :func:`chi2_test`.

    Attributes
    ----------
    p_value : float
    stat : float, Pearson's statistic
    dof : int
    integral : float, the density integrated over the whole sphere (should be 1)
    observed, expected : (b,) float64, counts of the pooled bins
    outside : int, samples that fell where the density integrates to zero
    """

    def __init__(self, p_value, stat, dof, integral, observed, expected, outside):
        self.p_value, self.stat, self.dof, self.integral = p_value, stat, dof, integral
        self.observed, self.expected, self.outside = observed, expected, outside

    def __repr__(self):
        return ("Chi2Result(p=%.3g, stat=%.1f, dof=%d, integral=%.6f, outside=%d)"
                % (self.p_value, self.stat, self.dof, self.integral, self.outside))


def _edges(x, n, lo, hi):
    q = np.quantile(x, np.linspace(0.0, 1.0, n + 1)[1:-1])
    e = np.unique(np.concatenate([[lo], q, [hi]]))
    keep = np.concatenate([[True], np.diff(e) > 1e-12 * (hi - lo)])
    e = e[keep]
    e[-1] = hi
    return e


def chi2_test(samples, pdf, pilot, n_z=24, n_phi=24, min_expected=5.0):
    """Pearson chi-square test of direction samples against a density on the sphere.

    Parameters
    ----------
    samples : (n, 3) float, the directions under test (unit, or normalised here)
    pdf : callable, (k, 3) float64 unit directions -> (k,) density per steradian
    pilot : (p, 3) float, directions from the same sampler with an independent stream;
        they fix the frame and the bin edges
    n_z, n_phi : int, bins in ``cos theta`` and in ``phi`` (before pooling)
    min_expected : float, bins expecting fewer samples are pooled into one

    Returns
    -------
    Chi2Result
    """
    from scipy.stats import chi2

    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 2 or samples.shape[1] != 3 or not np.all(np.isfinite(samples)):
        raise ValueError("samples must be finite, shape (n, 3), got %s" % (samples.shape,))
    n = samples.shape[0]
    R = frame_from(pilot)
    pz, pp = to_local(pilot, R)
    ze, pe = _edges(pz, n_z, -1.0, 1.0), _edges(pp, n_phi, -np.pi, np.pi)
    Z0, P0 = np.meshgrid(ze[:-1], pe[:-1], indexing="ij")
    Z1, P1 = np.meshgrid(ze[1:], pe[1:], indexing="ij")
    prob = integrate_cells(pdf, R, Z0, Z1, P0, P1)
    sz, sp = to_local(samples, R)
    iz = np.clip(np.searchsorted(ze, sz, side="right") - 1, 0, ze.size - 2)
    ip = np.clip(np.searchsorted(pe, sp, side="right") - 1, 0, pe.size - 2)
    obs = np.bincount(iz * (pe.size - 1) + ip, minlength=prob.size).astype(np.float64)
    expected = prob * n
    outside = int(np.sum(obs[prob <= 0]))
    low = expected < min_expected
    o = np.concatenate([obs[~low], [obs[low].sum()]]) if np.any(low) else obs
    e = np.concatenate([expected[~low], [expected[low].sum()]]) if np.any(low) else expected
    if np.any(low) and e[-1] < min_expected:  # the pool itself is too small: fold it in
        o = np.concatenate([o[:-2], [o[-2] + o[-1]]])
        e = np.concatenate([e[:-2], [e[-2] + e[-1]]])
    # Normalise to n: the statistic tests the shape; the integral is reported and tested apart.
    e = e * (n / e.sum())
    stat = float(np.sum((o - e) ** 2 / e))
    dof = o.size - 1
    p = 0.0 if outside else float(chi2.sf(stat, dof))
    return Chi2Result(p, stat, dof, float(prob.sum()), o, e, outside)
