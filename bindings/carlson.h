/* carlson.h: Carlson's symmetric elliptic integrals in double, for the C extension's
 * mixture weights (batch.c) and the LoD builder's exact lobe moments (lod_voxel.c);
 * pyvox/sggx.py (carlson_rg, _carlson_rf_rd) is the numpy reference. */
#ifndef PYVOX_CARLSON_H
#define PYVOX_CARLSON_H
#include <math.h>

/* Carlson's R_F(x, y, z) and R_D(x, y, z), z > 0, by duplication (Carlson 1995): ``steps``
 * halvings of the arguments' spread twice each, then the fifth-order series (as
 * pyvox.sggx._carlson_rf_rd, the numpy reference). */
static inline void carlson_rf_rd(double x, double y, double z, int steps, double *rf, double *rd)
{
    double acc = 0.0, fac = 1.0;
    for (int i = 0; i < steps; ++i) {
        double sx = sqrt(x), sy = sqrt(y), sz = sqrt(z);
        double lam = sx * sy + sy * sz + sz * sx;
        acc += fac / (sz * (z + lam));
        fac *= 0.25;
        x = 0.25 * (x + lam); y = 0.25 * (y + lam); z = 0.25 * (z + lam);
    }
    double a = (x + y + z) / 3.0, X = 1.0 - x / a, Y = 1.0 - y / a, Z = -(X + Y);
    double e2 = X * Y - Z * Z, e3 = X * Y * Z;
    *rf = (1.0 - e2 / 10.0 + e3 / 14.0 + e2 * e2 / 24.0 - 3.0 * e2 * e3 / 44.0) / sqrt(a);
    a = (x + y + 3.0 * z) / 5.0;
    X = 1.0 - x / a; Y = 1.0 - y / a; Z = -(X + Y) / 3.0;
    double xy = X * Y, zz = Z * Z;
    e2 = xy - 6.0 * zz;
    e3 = (3.0 * xy - 8.0 * zz) * Z;
    double e4 = 3.0 * (xy - zz) * zz, e5 = xy * zz * Z;
    *rd = 3.0 * acc + fac / (a * sqrt(a)) * (1.0 - 3.0 * e2 / 14.0 + e3 / 6.0 + 9.0 * e2 * e2 / 88.0
                                            - 3.0 * e4 / 22.0 - 9.0 * e2 * e3 / 52.0 + 3.0 * e5 / 26.0);
}

/* Total flake area 4 R_G(l0, l1, l2) of a lobe with eigenvalues l0 >= l1 >= l2 >= 0
 * (pyvox.sggx.flake_area): 2 R_G = m R_F - (lo - m)(hi - m) R_D / 3 + sqrt(lo hi / m) with
 * m the middle value, so no term is negative (DLMF 19.21.10). */
static inline double flake_area_eig(double hi, double mid, double lo)
{
    if (!(mid > 0.0)) return 2.0 * sqrt(hi > 0.0 ? hi : 0.0);
    double rf, rd;
    carlson_rf_rd(lo, hi, mid, 6, &rf, &rd);
    return 2.0 * (mid * rf - (lo - mid) * (hi - mid) * rd / 3.0 + sqrt(lo * hi / mid));
}

#endif
