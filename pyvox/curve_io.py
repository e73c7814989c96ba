"""Curve file readers and writers: TressFX .tfx (3, 4), Cem Yuksel's .bcc, OBJ polylines, .npz.

Formats (see ``../shared/data/MANIFEST.md``):

- TressFX, little-endian, header ``float version, uint32 numStrands, uint32
  numVerticesPerStrand``. Version 3: a 296-byte header, then float3 positions. Version
  4: a uint32 offset at byte 12, float4 positions (xyz, w unused) from that offset.
- BCC: a 64-byte header (``"BCC"``, byte count 0x44, curve type ``C0``/``BS``/``PL``,
  dimensions, up axis, uint64 curve and point counts, 40 info bytes), then per curve an
  int32 point count (negative: closed) and that many float32 points.
- OBJ: ``v`` records and ``l`` polyline records (1-based or negative indices, ``\\``
  continuation lines); a record whose last index repeats its first is a closed curve.

Conversions to Catmull-Rom (``convert``):

``"interpolate"`` (default)
    B-spline: the control points become the spline's own points at the knots,
    ``(B_{i-1} + 4 B_i + B_{i+1}) / 6`` (``samples_per_segment`` > 1 adds in-between
    points); the Catmull-Rom curve through them matches the B-spline at every knot with
    an error of order ``h^3`` between. Polyline: its vertices are the control points.
``"exact"``
    Every span becomes its own 4-point curve with phantom ends (``Curves.ends ==
    "phantom"``) whose Catmull-Rom span *is* the B-spline span (or the straight polyline
    edge): equal end points and end derivatives make the two cubics identical. Costs 4
    points a span, and frames are not carried across spans.

Every reader raises ``ValueError`` naming the file and what is wrong with it (truncated,
wrong magic, counts that disagree with the size) instead of returning garbage.
"""
import functools
import json
import os
import struct
import zipfile

import numpy as np

from .curves import Curves, _ranges, _segment_table
from .fileio import atomic_path

NPZ_VERSION = 1
_TFX3_HEADER = 296
_BCC_HEADER = 64
_BCC_TYPES = ("C0", "BS", "PL")
_CONVERT = ("interpolate", "exact")


def _caller_level():
    """The ``stacklevel`` of the first frame outside pyvox, for a warning raised here."""
    import sys
    here = os.path.dirname(os.path.abspath(__file__))
    f, level = sys._getframe(1), 1
    while f is not None and os.path.abspath(f.f_code.co_filename).startswith(here):
        f, level = f.f_back, level + 1
    return level


def _names_file(reader):
    """A reader whose ValueErrors name the file: those of ``Curves``' own checks (a NaN
    point, a closed curve of 2 points, arrays that disagree) did not, so with several inputs
    a user could not tell which one failed."""
    @functools.wraps(reader)
    def read(path, *args, **kwargs):
        try:
            return reader(path, *args, **kwargs)
        except ValueError as exc:
            name = os.fspath(path)
            if name in str(exc):
                raise
            raise ValueError("%s: %s" % (name, exc)) from exc
    return read


def load(path, radius=0.0, convert="interpolate", samples_per_segment=1):
    """Read a curve file, choosing the reader by extension.

    Parameters
    ----------
    path : str or path-like, ``.tfx``, ``.bcc``, ``.obj`` or ``.npz``
    radius : float or array, radius for formats that store none (tfx, bcc, obj)
    convert : {"interpolate", "exact"}, how BCC B-splines and polylines become
        Catmull-Rom curves (module doc)
    samples_per_segment : int, points per B-spline span with ``convert="interpolate"``

    Returns
    -------
    Curves
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".tfx":
        return read_tfx(path, radius)
    if ext == ".bcc":
        return read_bcc(path, radius, convert, samples_per_segment)
    if ext == ".obj":
        return read_obj(path, radius, convert)
    if ext == ".npz":
        return read_npz(path)
    raise ValueError("%s: unknown curve file extension %r (use .tfx, .bcc, .obj or .npz)" % (path, ext))


def save(curves, path):
    """Write ``curves`` to ``.npz``, ``.bcc`` (type C0) or ``.obj``, atomically."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    writers = {".npz": write_npz, ".bcc": write_bcc, ".obj": write_obj}
    if ext not in writers:
        raise ValueError("%s: curves save to .npz, .bcc or .obj, not %r" % (path, ext))
    if ext != ".npz" and curves.ends != "duplicate":
        raise ValueError("%s: only .npz keeps ends=%r curves" % (path, curves.ends))
    writers[ext](curves, path)


def _read(path):
    with open(path, "rb") as f:
        return f.read()


# ---- TressFX ---------------------------------------------------------------------------
@_names_file
def read_tfx(path, radius=0.0):
    """TressFX 3.x or 4.x strands: every strand has ``numVerticesPerStrand`` points."""
    data = _read(path)
    if len(data) < 16:
        raise ValueError("%s: %d bytes is too short for a TressFX header" % (path, len(data)))
    version = float(np.frombuffer(data, "<f4", 1)[0])
    n_strands, n_verts = (int(x) for x in np.frombuffer(data, "<u4", 2, offset=4))
    if not (np.isfinite(version) and 3.0 <= version < 5.0):
        raise ValueError("%s: not a TressFX 3/4 file (version field reads %r)" % (path, version))
    if n_strands == 0 or n_verts < 2:
        raise ValueError("%s: TressFX header gives %d strands of %d vertices" % (path, n_strands, n_verts))
    n = n_strands * n_verts
    if version < 4.0:
        start, stride = _TFX3_HEADER, 3
        need = start + n * 12
        if len(data) != need:
            raise ValueError("%s: TressFX 3 with %d strands x %d vertices is %d bytes (296-byte header "
                             "+ float3 positions), the file has %d: truncated or corrupt"
                             % (path, n_strands, n_verts, need, len(data)))
    else:
        start, stride = int(np.frombuffer(data, "<u4", 1, offset=12)[0]), 4
        need = start + n * 16
        if start < 16 or len(data) < need:
            raise ValueError("%s: TressFX 4 positions at byte %d need %d bytes, the file has %d: "
                             "truncated or corrupt" % (path, start, need, len(data)))
    pos = np.frombuffer(data, "<f4", n * stride, offset=start).reshape(n, stride)[:, :3]
    _finite_points(path, pos)
    return Curves(pos, np.full(n_strands, n_verts, np.int64), radius)


def _finite_points(path, pos):
    bad = ~np.isfinite(pos).all(axis=1)
    if bad.any():
        raise ValueError("%s: point %d is NaN or Inf (corrupt file?)" % (path, int(np.flatnonzero(bad)[0])))


# ---- BCC -------------------------------------------------------------------------------
def read_bcc_raw(path):
    """Parse a BCC file without conversion.

    Returns
    -------
    dict with ``type`` (str), ``points`` ((P, 3) float32), ``counts`` ((C,) int64),
    ``closed`` ((C,) bool), ``info`` (str)
    """
    data = _read(path)
    if len(data) < _BCC_HEADER:
        raise ValueError("%s: %d bytes is too short for a BCC header (64)" % (path, len(data)))
    if data[:3] != b"BCC" or data[3] != 0x44:
        raise ValueError("%s: not a BCC file (magic %r, byte count 0x%02x; want b'BCC', 0x44)"
                         % (path, data[:3], data[3]))
    ctype = data[4:6].decode("ascii", "replace")
    dims = data[6]
    n_curves, n_points = (int(x) for x in np.frombuffer(data, "<u8", 2, offset=8))
    if ctype not in _BCC_TYPES:
        raise ValueError("%s: BCC curve type %r is not supported (C0, BS, PL)" % (path, ctype))
    if dims != 3:
        raise ValueError("%s: BCC dimensions %d; pyvox reads 3-D curves" % (path, dims))
    if n_points * 12 + n_curves * 4 != len(data) - _BCC_HEADER:
        raise ValueError("%s: header promises %d curves and %d points (%d bytes of data) but %d bytes follow: "
                         "truncated or corrupt" % (path, n_curves, n_points, n_points * 12 + n_curves * 4,
                                                   len(data) - _BCC_HEADER))
    counts = np.empty(n_curves, np.int64)
    starts = np.empty(n_curves, np.int64)
    at = _BCC_HEADER
    for c in range(n_curves):
        counts[c] = struct.unpack_from("<i", data, at)[0]
        starts[c] = at + 4
        at += 4 + 12 * abs(int(counts[c]))
        if at > len(data):
            raise ValueError("%s: curve %d (%d points) runs past the end of the file" % (path, c, abs(counts[c])))
    closed = counts < 0
    counts = np.abs(counts)
    if at != len(data) or int(counts.sum()) != n_points:
        raise ValueError("%s: curve records hold %d points, the header says %d" % (path, int(counts.sum()), n_points))
    # Points of all curves at once: float32 indices of every record's payload.
    words = _ranges((starts - _BCC_HEADER) // 4, counts * 3)
    floats = np.frombuffer(data, "<f4", (len(data) - _BCC_HEADER) // 4, offset=_BCC_HEADER)
    points = floats[words].reshape(-1, 3)
    _finite_points(path, points)
    info = data[24:64].split(b"\0", 1)[0].decode("ascii", "replace")
    return {"type": ctype, "points": points, "counts": counts, "closed": closed, "info": info}


@_names_file
def read_bcc(path, radius=0.0, convert="interpolate", samples_per_segment=1):
    """Read a BCC file as Catmull-Rom :class:`Curves` (see the module doc for ``convert``)."""
    if convert not in _CONVERT:
        raise ValueError("convert must be one of %s, got %r" % (_CONVERT, convert))
    raw = read_bcc_raw(path)
    p, counts, closed = raw["points"], raw["counts"], raw["closed"]
    bad = counts < 2
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise ValueError("%s: curve %d has %d point(s)" % (path, c, counts[c]))
    if raw["type"] == "C0":
        return Curves(p, counts, radius, closed=closed)
    if raw["type"] == "PL":
        if convert == "interpolate":
            return Curves(p, counts, radius, closed=closed)
        return polyline_to_catmull_rom(p, counts, closed, radius)
    short = (~closed) & (counts < 4)
    if short.any():
        c = int(np.flatnonzero(short)[0])
        raise ValueError("%s: open B-spline curve %d has %d points; it needs at least 4" % (path, c, counts[c]))
    if convert == "exact":
        return bspline_to_catmull_rom(p, counts, closed, radius)
    return sample_bspline(p, counts, closed, radius, samples_per_segment)


_BS = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]], np.float64) / 6.0


def _spans(counts, closed):
    """Control point indices (S, 4) of every uniform B-spline span, and the span's curve."""
    offsets = np.concatenate([[0], np.cumsum(counts)])
    return _segment_table(counts, offsets, closed, "phantom")


def sample_bspline(points, counts, closed, radius=0.0, samples_per_segment=1):
    """Catmull-Rom control points on a uniform cubic B-spline: ``samples_per_segment`` a span.

    An open curve of n control points (n - 3 spans) gives ``(n - 3) * k + 1`` points, a
    closed one ``n * k``; with k = 1 the points are the knots.
    """
    k = int(samples_per_segment)
    if k < 1:
        raise ValueError("samples_per_segment must be >= 1, got %r" % samples_per_segment)
    counts, closed = np.asarray(counts, np.int64), np.asarray(closed, bool)
    idx, curve = _spans(counts, closed)
    p = np.asarray(points, np.float64)
    u = np.arange(k) / k
    basis = np.stack([np.ones_like(u), u, u * u, u ** 3], axis=1) @ _BS  # (k, 4)
    ctrl = p[idx]  # (S, 4, 3)
    out = np.einsum("kj,sjd->skd", basis, ctrl).reshape(-1, 3)
    spans = np.where(closed, counts, counts - 3)
    new_counts = spans * k + np.where(closed, 0, 1)
    # An open curve also needs its final knot, after its last span's samples.
    ends = np.flatnonzero(~closed)
    if ends.size:
        last_span = np.cumsum(spans)[ends] - 1
        tail = _BS.sum(axis=0) @ ctrl[last_span].transpose(1, 0, 2).reshape(4, -1)
        pos = np.cumsum(spans * k)[ends]
        out = np.insert(out, pos, tail.reshape(-1, 3), axis=0)
    return Curves(out, new_counts, _span_radius(radius, counts, new_counts), closed=closed)


def _span_radius(radius, counts, new_counts):
    r = np.asarray(radius, np.float64)
    if r.ndim == 0 or r.shape[0] == counts.shape[0]:
        return r
    raise ValueError("radius for converted curves must be a scalar or one per curve (%d,)" % counts.shape[0])


def bspline_to_catmull_rom(points, counts, closed, radius=0.0):
    """Exact conversion: each B-spline span becomes one phantom-ended Catmull-Rom curve.

    Span controls ``B0..B3`` give ``P1 = (B0 + 4 B1 + B2)/6``, ``P2 = (B1 + 4 B2 + B3)/6``
    (the span's end points) and ``P0 = P2 - (B2 - B0)``, ``P3 = P1 + (B3 - B1)`` so that
    the Catmull-Rom end derivatives ``(P2 - P0)/2`` and ``(P3 - P1)/2`` equal the
    B-spline's ``(B2 - B0)/2`` and ``(B3 - B1)/2``.
    """
    counts, closed = np.asarray(counts, np.int64), np.asarray(closed, bool)
    idx, curve = _spans(counts, closed)
    b = np.asarray(points, np.float64)[idx]
    p1 = (b[:, 0] + 4 * b[:, 1] + b[:, 2]) / 6
    p2 = (b[:, 1] + 4 * b[:, 2] + b[:, 3]) / 6
    p0 = p2 - (b[:, 2] - b[:, 0])
    p3 = p1 + (b[:, 3] - b[:, 1])
    return _phantom(p0, p1, p2, p3, curve, radius, counts)


def polyline_to_catmull_rom(points, counts, closed, radius=0.0):
    """Exact conversion of polyline edges ``a -> b``: phantoms ``2a - b`` and ``2b - a``."""
    counts, closed = np.asarray(counts, np.int64), np.asarray(closed, bool)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    idx, curve = _segment_table(counts, offsets, closed, "duplicate")
    p = np.asarray(points, np.float64)
    a, b = p[idx[:, 1]], p[idx[:, 2]]
    return _phantom(2 * a - b, a, b, 2 * b - a, curve, radius, counts)


def _phantom(p0, p1, p2, p3, curve, radius, counts):
    r = _span_radius(radius, counts, None)
    r = r if r.ndim == 0 else r[curve]
    pts = np.stack([p0, p1, p2, p3], axis=1).reshape(-1, 3)
    return Curves(pts, np.full(p0.shape[0], 4, np.int64), r, material_ids=curve.astype(np.int64),
                  ends="phantom")


def write_bcc(curves, path):
    """Write type-C0 BCC (points, counts, closed flags; radius and normals are not kept)."""
    header = bytearray(_BCC_HEADER)
    header[0:3], header[3], header[4:6], header[6], header[7] = b"BCC", 0x44, b"C0", 3, 2
    header[8:24] = np.array([curves.n_curves, curves.n_points], "<u8").tobytes()
    header[24:24 + 11] = b"pyvox curve"
    counts = np.where(curves.closed, -curves.counts, curves.counts).astype("<i4")
    body = np.empty(curves.n_points * 3 + curves.n_curves, "<f4")
    # Each record: its int32 count (bit-copied into the float32 stream), then its points.
    heads = curves.offsets[:-1] * 3 + np.arange(curves.n_curves)
    body.view("<i4")[heads] = counts
    mask = np.ones(body.shape[0], bool)
    mask[heads] = False
    body[mask] = curves.world_points().astype("<f4").reshape(-1)  # BCC: float32 world coordinates
    with atomic_path(path, suffix=".bcc") as tmp:
        with open(tmp, "wb") as f:
            f.write(bytes(header))
            f.write(body.tobytes())


# ---- OBJ polylines ---------------------------------------------------------------------
@_names_file
def read_obj(path, radius=0.0, convert="interpolate"):
    """OBJ ``l`` records as curves; chained 2-vertex records (``l a b``, ``l b c``) are joined."""
    if convert not in _CONVERT:
        raise ValueError("convert must be one of %s, got %r" % (_CONVERT, convert))
    try:
        text = _read(path).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError("%s: not a text OBJ file (%s)" % (path, exc)) from exc
    if text.rstrip().endswith("\\"):
        raise ValueError("%s: the file ends inside a continued line: truncated" % path)
    verts, lines, faces = [], [], 0
    logical = list(_logical_lines(text))
    if logical and logical[-1][2] and not text.endswith("\n"):
        raise ValueError("%s: the file stops without a newline inside a continued record: truncated" % path)
    for no, line, _ in logical:
        fields = line.split()
        if not fields:
            continue
        try:
            if fields[0] == "v":
                if len(fields) < 4:
                    raise ValueError("a vertex needs 3 coordinates")
                verts.append([float(x) for x in fields[1:4]])
            elif fields[0] == "l":
                if len(fields) < 3:
                    raise ValueError("a polyline needs at least 2 vertices")
                ids = [int(f.split("/")[0]) for f in fields[1:]]
                n = len(verts)
                if 0 in ids:
                    raise ValueError("vertex index 0: OBJ indices start at 1 (or count back from -1)")
                back = [i for i in ids if i < 0 and n + i < 0]
                if back:
                    raise ValueError("vertex index %d counts back past the %d vertices before it" % (back[0], n))
                lines.append((no, [i - 1 if i > 0 else n + i for i in ids]))
            elif fields[0] == "f":
                faces += 1
        except ValueError as exc:
            raise ValueError("%s line %d: %s" % (path, no, exc)) from exc
    if not lines:
        raise ValueError("%s: no 'l' polyline records" % path)
    if faces:
        import warnings
        warnings.warn("%s: its %d faces are not curves and are left out (pyvox.Mesh.load reads them)" % (path, faces),
                      stacklevel=_caller_level())
    v = np.array(verts, np.float64).reshape(-1, 3)
    polys = []
    for no, ids in lines:
        bad = [i for i in ids if not 0 <= i < v.shape[0]]
        if bad:
            raise ValueError("%s line %d: vertex index %d out of range (%d vertices): truncated or corrupt"
                             % (path, no, bad[0] + 1, v.shape[0]))
        if polys and len(ids) == 2 and polys[-1][-1] == ids[0]:
            polys[-1].append(ids[1])
        else:
            polys.append(list(ids))
    closed = np.array([len(p) > 2 and p[0] == p[-1] for p in polys])
    polys = [p[:-1] if c else p for p, c in zip(polys, closed)]
    counts = np.array([len(p) for p in polys], np.int64)
    pts = v[np.concatenate(polys)]
    if convert == "exact":
        return polyline_to_catmull_rom(pts, counts, closed, radius)
    return Curves(pts, counts, radius, closed=closed)


def _logical_lines(text):
    """(first line number, text, was continued) with ``\\``-continued lines joined."""
    buf, start = [], None
    for no, line in enumerate(text.splitlines(), 1):
        s = line.rstrip()
        if start is None:
            start = no
        if s.endswith("\\"):
            buf.append(s[:-1])
            continue
        buf.append(s)
        yield start, " ".join(buf), len(buf) > 1
        buf, start = [], None


def write_obj(curves, path):
    """Write ``v`` and ``l`` records (a closed curve repeats its first index)."""
    lines = ["# pyvox curves: %d curves, %d points" % (curves.n_curves, curves.n_points)]
    far = curves.origin.any()  # stored from an origin: world coordinates in full
    fmt, pts = ("v %.17g %.17g %.17g", curves.world_points()) if far else ("v %.9g %.9g %.9g", curves.points)
    lines += [fmt % tuple(p) for p in pts]
    for c in range(curves.n_curves):
        ids = list(range(int(curves.offsets[c]) + 1, int(curves.offsets[c + 1]) + 1))
        if curves.closed[c]:
            ids.append(ids[0])
        lines.append("l " + " ".join(map(str, ids)))
    with atomic_path(path, suffix=".obj") as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")


# ---- pyvox .npz ------------------------------------------------------------------------
def write_npz(curves, path):
    """Everything a Curves holds, with a format version."""
    meta = {"kind": "curves", "version": NPZ_VERSION, "ends": curves.ends}
    arrays = {"points": curves.points, "counts": curves.counts, "radius": curves.radius,
              "material_ids": curves.material_ids, "closed": curves.closed}
    if curves.origin.any():  # points from it (Curves: origin); absent, (0, 0, 0), as before
        arrays["origin"] = curves.origin
    if curves.normals is not None:
        arrays["normals"] = curves.normals
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, __meta__=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)


def _check_origin(path, origin):
    if np.shape(origin) != (3,) or not np.issubdtype(np.asarray(origin).dtype, np.floating) \
            or not np.isfinite(origin).all():
        raise ValueError("%s: its curves' origin must be 3 finite floats, got %r" % (path, origin))


@_names_file
def read_npz(path):
    """Read a ``.npz`` written by :func:`write_npz`."""
    # np.load treats a non-zip file as a pickle and fails with a misleading message.
    if os.path.exists(path) and not zipfile.is_zipfile(path):
        raise ValueError("%s is truncated or corrupt: not a zip (.npz) archive" % path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise ValueError("%s is not a pyvox file (no __meta__ record)" % path)
            meta = json.loads(bytes(z["__meta__"]).decode())
            data = {k: z[k] for k in z.files if k != "__meta__"}
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError("%s is truncated or corrupt: %s" % (path, exc)) from exc
    if meta.get("kind") != "curves":
        raise ValueError("%s holds a pyvox %r, not curves" % (path, meta.get("kind")))
    if meta.get("version") != NPZ_VERSION:
        raise ValueError("%s has curves format version %r; this pyvox reads %d" % (path, meta.get("version"), NPZ_VERSION))
    try:
        origin = data.get("origin", np.zeros(3))
        _check_origin(path, origin)
        return Curves(data["points"], data["counts"], data["radius"], data.get("normals"),
                      data["material_ids"], data["closed"], meta.get("ends", "duplicate"), origin=origin,
                      _stored=True)
    except KeyError as exc:
        raise ValueError("%s lacks the record %s" % (path, exc)) from exc
