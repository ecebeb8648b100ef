/* gdn_core's compiled loops, called through ctypes (gdn_core.loops): the gripper's
 * spheres against a cloud's cell list (gdn_core.sphere_overlap) and farthest-point sampling
 * (gdn_core.pointcloud). Plain C99 on float64 and int64 arrays, no Python API. Built with the
 * package (pyproject.toml, ext-modules) at -O3 with -ffp-contract=off: every product is rounded
 * before it is added, as in NumPy, so the numbers do not depend on the CPU's FMA units. */

#include <math.h>
#include <stdint.h>

static int64_t max64(int64_t a, int64_t b) { return a > b ? a : b; }
static int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }

/* The cells (i, j, k) a sphere at x of reach `reach` must visit: the cell ranges along each
 * axis, clipped to the grid; 0 when the sphere lies farther than reach outside the grid. */
static int cell_range(const double *x, double reach, const double *lo, double cell,
                      const int64_t *dims, int64_t *first, int64_t *last) {
    int64_t r = (int64_t)ceil(reach / cell);
    for (int a = 0; a < 3; a++) {
        if (x[a] < lo[a] - reach || x[a] > lo[a] + (double)dims[a] * cell + reach) return 0;
        int64_t q = (int64_t)floor((x[a] - lo[a]) / cell);
        first[a] = max64(q - r, 0);
        last[a] = min64(q + r, dims[a] - 1);
        if (first[a] > last[a]) return 0;
    }
    return 1;
}

/* cost[b] = Σ_s Σ_j relu(thr_s − ‖x_bs − p_j‖) and grad[b] = [Σ_s g_s, Σ_s (x_bs − lever_b) × g_s]
 * with g_s = ∂/∂x_bs = −Σ_j (x_bs − p_j) / ‖x_bs − p_j‖ over the pairs closer than thr_s (none
 * at d = 0). x (B, S, 3), thresholds (S,), levers (B, 3), cost (B,), grad (B, 6). */
void overlap_terms(const double *x, int64_t B, int64_t S, const double *thresholds,
                   const double *levers, const double *points, const int64_t *starts,
                   const double *lo, double cell, const int64_t *dims, double *cost,
                   double *grad) {
    for (int64_t b = 0; b < B; b++) {
        double c_b = 0.0, f[3] = {0.0, 0.0, 0.0}, e[3] = {0.0, 0.0, 0.0};
        for (int64_t s = 0; s < S; s++) {
            const double *xs = x + 3 * (b * S + s);
            double thr = thresholds[s];
            int64_t first[3], last[3];
            if (!(thr > 0.0) || !cell_range(xs, thr, lo, cell, dims, first, last)) continue;
            double thr2 = thr * thr, c_s = 0.0, g0 = 0.0, g1 = 0.0, g2 = 0.0;
            for (int64_t i = first[0]; i <= last[0]; i++) {
                for (int64_t j = first[1]; j <= last[1]; j++) {
                    int64_t row = (i * dims[1] + j) * dims[2];
                    for (int64_t p = starts[row + first[2]]; p < starts[row + last[2] + 1]; p++) {
                        double d0 = xs[0] - points[3 * p], d1 = xs[1] - points[3 * p + 1],
                               d2 = xs[2] - points[3 * p + 2];
                        double dd = d0 * d0 + d1 * d1 + d2 * d2;
                        if (dd < thr2) {
                            double d = sqrt(dd);
                            c_s += thr - d;
                            if (d > 0.0) {
                                g0 -= d0 / d;
                                g1 -= d1 / d;
                                g2 -= d2 / d;
                            }
                        }
                    }
                }
            }
            c_b += c_s;
            f[0] += g0;
            f[1] += g1;
            f[2] += g2;
            const double *lever = levers + 3 * b;
            double l0 = xs[0] - lever[0], l1 = xs[1] - lever[1], l2 = xs[2] - lever[2];
            e[0] += l1 * g2 - l2 * g1;
            e[1] += l2 * g0 - l0 * g2;
            e[2] += l0 * g1 - l1 * g0;
        }
        cost[b] = c_b;
        for (int a = 0; a < 3; a++) {
            grad[6 * b + a] = f[a];
            grad[6 * b + 3 + a] = e[a];
        }
    }
}

/* out[m] = min(cap, min_j ‖x_m − p_j‖ − r_m): x (M, 3), radii (M,), out (M,). */
void sphere_gaps(const double *x, int64_t M, const double *radii, double cap,
                 const double *points, const int64_t *starts, const double *lo, double cell,
                 const int64_t *dims, double *out) {
    for (int64_t m = 0; m < M; m++) {
        const double *xm = x + 3 * m;
        double reach = radii[m] + cap, best = reach * reach;
        int64_t first[3], last[3];
        out[m] = cap;
        if (!cell_range(xm, reach, lo, cell, dims, first, last)) continue;
        for (int64_t i = first[0]; i <= last[0]; i++) {
            for (int64_t j = first[1]; j <= last[1]; j++) {
                int64_t row = (i * dims[1] + j) * dims[2];
                for (int64_t p = starts[row + first[2]]; p < starts[row + last[2] + 1]; p++) {
                    double d0 = xm[0] - points[3 * p], d1 = xm[1] - points[3 * p + 1],
                           d2 = xm[2] - points[3 * p + 2];
                    double dd = d0 * d0 + d1 * d1 + d2 * d2;
                    if (dd < best) best = dd;
                }
            }
        }
        if (best < reach * reach) {
            double gap = sqrt(best) - radii[m];
            out[m] = gap < cap ? gap : cap;
        }
    }
}

/* Farthest-point sampling: p (3, n) coordinates by axis, order (m,) with order[0] set; fills
 * order[1:]. min_d2 (n,) starts at +inf. Each pick is the point farthest from those before
 * (ties: the lowest index); a pick's −inf rules it out, however close its duplicates. One pass
 * per pick updates the distances and finds their maximum (half the time of two passes). */
void farthest_points(const double *p, int64_t n, int64_t *order, int64_t m, double *min_d2) {
    const double *x = p, *y = p + n, *z = p + 2 * n;
    int64_t last = order[0];
    for (int64_t i = 1; i < m; i++) {
        min_d2[last] = -INFINITY;
        double x0 = x[last], y0 = y[last], z0 = z[last], best = -INFINITY;
        int64_t arg = 0;
        for (int64_t j = 0; j < n; j++) {
            double dx = x[j] - x0, dy = y[j] - y0, dz = z[j] - z0;
            double d = dx * dx + dy * dy + dz * dz;
            double v = d < min_d2[j] ? d : min_d2[j];
            min_d2[j] = v;
            if (v > best) { /* strictly: ties go to the lowest index */
                best = v;
                arg = j;
            }
        }
        order[i] = last = arg;
    }
}
