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

__all__ = ["frame_from", "to_local", "integrate_cells", "sphere_integral", "Chi2Bins", "chi2_test", "Chi2Result"]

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


def sphere_integral(f, R=None, n_phi=32, rtol=1e-7):
    """Integral of ``f`` over the sphere, for densities peaked at the poles or the equator.

    Cells of ``(cos theta, phi)`` about frame ``R``, their ``cos theta`` edges geometric
    towards -1, 0 and 1 (down to 1e-9), so a lobe of roughness 1e-2 (width 1e-4 in
    ``cos theta``) at a pole, or a fiber's band at the equator, spans many cells.

    Parameters
    ----------
    f : callable, (k, 3) float64 unit directions -> (k,) float64
    R : (3, 3) frame, rows x, y, z (default identity)
    n_phi : int, cells in phi
    rtol : float, see :func:`integrate_cells`

    Returns
    -------
    float
    """
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    g = np.geomspace(1e-9, 0.5, 30)
    half = np.unique(np.concatenate([[0.0], g, 1.0 - g, [1.0]]))
    ze = np.unique(np.concatenate([-half, half]))
    pe = np.linspace(-np.pi, np.pi, n_phi + 1)
    Z0, P0 = np.meshgrid(ze[:-1], pe[:-1], indexing="ij")
    Z1, P1 = np.meshgrid(ze[1:], pe[1:], indexing="ij")
    return float(integrate_cells(f, R, Z0, Z1, P0, P1, rtol=rtol).sum())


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


class Chi2Bins:
    """Bins fixed by a pilot sample and the density integrated over each of them.

    Built once per density and reused for every sampler tested against it (numpy, C and
    OpenCL draw from the same distribution).

    Parameters
    ----------
    pdf : callable, (k, 3) float64 unit directions -> (k,) density per steradian
    pilot : (p, 3) float, directions from the sampler with an independent stream; they
        fix the frame and the bin edges
    n_z, n_phi : int, bins in ``cos theta`` and in ``phi`` (before pooling)

    Attributes
    ----------
    prob : (n_z * n_phi,) float64, the density's integral over each bin
    integral : float, ``prob.sum()``, the integral over the sphere
    """

    def __init__(self, pdf, pilot, n_z=24, n_phi=24):
        self.R = frame_from(pilot)
        pz, pp = to_local(pilot, self.R)
        self.ze, self.pe = _edges(pz, n_z, -1.0, 1.0), _edges(pp, n_phi, -np.pi, np.pi)
        Z0, P0 = np.meshgrid(self.ze[:-1], self.pe[:-1], indexing="ij")
        Z1, P1 = np.meshgrid(self.ze[1:], self.pe[1:], indexing="ij")
        self.prob = integrate_cells(pdf, self.R, Z0, Z1, P0, P1)
        self.integral = float(self.prob.sum())

    def counts(self, samples):
        """Samples per bin, (n_z * n_phi,) float64."""
        sz, sp = to_local(samples, self.R)
        iz = np.clip(np.searchsorted(self.ze, sz, side="right") - 1, 0, self.ze.size - 2)
        ip = np.clip(np.searchsorted(self.pe, sp, side="right") - 1, 0, self.pe.size - 2)
        return np.bincount(iz * (self.pe.size - 1) + ip, minlength=self.prob.size).astype(np.float64)

    def test(self, samples, min_expected=5.0):
        """Pearson's test of ``samples`` (n, 3) against the binned density.

        Bins expecting fewer than ``min_expected`` samples are pooled into one. The
        expected counts are scaled to sum to n: the statistic tests the shape, while the
        normalisation is :attr:`integral`, tested apart.

        Returns
        -------
        Chi2Result
        """
        from scipy.stats import chi2

        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[1] != 3 or not np.all(np.isfinite(samples)):
            raise ValueError("samples must be finite, shape (n, 3), got %s" % (samples.shape,))
        n = samples.shape[0]
        obs = self.counts(samples)
        expected = self.prob * (n / self.integral)
        outside = int(np.sum(obs[self.prob <= 0]))
        low = expected < min_expected
        o, e = obs[~low], expected[~low]
        if np.any(low):
            o, e = np.append(o, obs[low].sum()), np.append(e, expected[low].sum())
            if e[-1] < min_expected:  # the pool itself is too small: fold it into a bin
                o, e = np.append(o[:-2], o[-2] + o[-1]), np.append(e[:-2], e[-2] + e[-1])
        stat = float(np.sum((o - e) ** 2 / e))
        dof = o.size - 1
        p = 0.0 if outside else float(chi2.sf(stat, dof))
        return Chi2Result(p, stat, dof, self.integral, o, e, outside)


def chi2_test(samples, pdf, pilot, n_z=24, n_phi=24, min_expected=5.0):
    """Pearson chi-square test of direction samples against a density on the sphere.

    Shorthand for ``Chi2Bins(pdf, pilot, n_z, n_phi).test(samples, min_expected)``.

    Returns
    -------
    Chi2Result
    """
    return Chi2Bins(pdf, pilot, n_z, n_phi).test(samples, min_expected)
