/* gdn_core's compiled loops, called through ctypes (gdn_core.loops): the gripper's
 * spheres against a cloud's cell list (gdn_core.guidance), farthest-point sampling
 * (gdn_core.pointcloud), SO(3) Exp, Log and quaternions (gdn_core.so3), the table's cost
 * (gdn_core.table), IGSO(3) quantiles (gdn_core.igso3) and the evaluator's hand-frame crops
 * (gdn_core.hand_crop). Plain C99 on float64 and int64
 * arrays, no Python API. Built with the package where a C compiler is found (setup.py, an
 * optional extension; without it gdn_core.loops_numpy runs) at -O3 with -ffp-contract=off:
 * every product is rounded before it is added, as in NumPy, so the numbers do not depend on
 * the CPU's FMA units. */

#include <math.h>
#include <stdint.h>

static int64_t max64(int64_t a, int64_t b) { return a > b ? a : b; }
static int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }

/* The cells a sphere at x of reach `reach` must visit, row by row: a row is the cells (i, j, k)
 * for k in [first[2], last[2]], whose points are contiguous in the cell order. */
typedef struct {
    int64_t first[3], last[3], i, j;
} CellRows;

/* Start `rows` for the sphere at x: 0 when it lies farther than reach outside the grid (no
 * point within reach), else 1, the ranges along each axis clipped to the grid. */
static int cell_rows(const double *x, double reach, const double *lo, double cell,
                     const int64_t *dims, CellRows *rows) {
    /* written so that NaN fails every test: a NaN centre or reach visits no cell (a cast of
     * NaN or of a double past int64's range to int64 is undefined behaviour) */
    double reach_cells = ceil(reach / cell);
    if (!(reach_cells >= 0.0)) return 0;
    int64_t r = reach_cells < 4e9 ? (int64_t)reach_cells : (int64_t)4e9;
    for (int a = 0; a < 3; a++) {
        if (!(x[a] >= lo[a] - reach && x[a] <= lo[a] + (double)dims[a] * cell + reach)) return 0;
        double cells = floor((x[a] - lo[a]) / cell);
        if (!(cells > -4e9 && cells < 4e9)) return 0; /* a reach too large for the grid */
        int64_t q = (int64_t)cells;
        rows->first[a] = max64(q - r, 0);
        rows->last[a] = min64(q + r, dims[a] - 1);
        if (rows->first[a] > rows->last[a]) return 0;
    }
    rows->i = rows->first[0];
    rows->j = rows->first[1];
    return 1;
}

/* The next row's points [*begin, *end); 0 when the rows are done. */
static int next_row(CellRows *rows, const int64_t *starts, const int64_t *dims, int64_t *begin,
                    int64_t *end) {
    if (rows->i > rows->last[0]) return 0;
    int64_t row = (rows->i * dims[1] + rows->j) * dims[2];
    *begin = starts[row + rows->first[2]];
    *end = starts[row + rows->last[2] + 1];
    if (++rows->j > rows->last[1]) {
        rows->j = rows->first[1];
        rows->i++;
    }
    return 1;
}

/* ‖x − p‖² with d = x − p. */
static inline double diff_sq(const double *x, const double *p, double *d) {
    d[0] = x[0] - p[0];
    d[1] = x[1] - p[1];
    d[2] = x[2] - p[2];
    return d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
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
            CellRows rows;
            if (!(thr > 0.0) || !cell_rows(xs, thr, lo, cell, dims, &rows)) continue;
            double thr2 = thr * thr, c_s = 0.0, g0 = 0.0, g1 = 0.0, g2 = 0.0;
            int64_t begin, end;
            while (next_row(&rows, starts, dims, &begin, &end)) {
                for (int64_t p = begin; p < end; p++) {
                    double diff[3], dd = diff_sq(xs, points + 3 * p, diff);
                    if (dd < thr2) {
                        double d = sqrt(dd);
                        c_s += thr - d;
                        if (d > 0.0) {
                            g0 -= diff[0] / d;
                            g1 -= diff[1] / d;
                            g2 -= diff[2] / d;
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
        CellRows rows;
        out[m] = cap;
        if (!cell_rows(xm, reach, lo, cell, dims, &rows)) continue;
        int64_t begin, end;
        while (next_row(&rows, starts, dims, &begin, &end)) {
            for (int64_t p = begin; p < end; p++) {
                double diff[3], dd = diff_sq(xm, points + 3 * p, diff);
                if (dd < best) best = dd;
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

/* SO(3) Exp (Rodrigues): v (n, 3) axis-angle → R (n, 3, 3) = I + a K + b K², a = sin θ / θ,
 * b = (1 − cos θ) / θ², their Taylor series below θ = 1e-4 (gdn_core.so3.rotvec_to_rotmat). */
void rotvec_to_rotmat(const double *v, int64_t n, double *R) {
    for (int64_t i = 0; i < n; i++) {
        double x = v[3 * i], y = v[3 * i + 1], z = v[3 * i + 2];
        double t2 = x * x + y * y + z * z, t = sqrt(t2), a, b;
        if (t < 1e-4) {
            a = 1.0 - t2 / 6.0;
            b = 0.5 - t2 / 24.0;
        } else {
            a = sin(t) / t;
            b = (1.0 - cos(t)) / (t * t);
        }
        double *r = R + 9 * i;
        r[0] = 1.0 + b * (-z * z - y * y);
        r[1] = a * -z + b * (x * y);
        r[2] = a * y + b * (x * z);
        r[3] = a * z + b * (x * y);
        r[4] = 1.0 + b * (-z * z - x * x);
        r[5] = a * -x + b * (y * z);
        r[6] = a * -y + b * (x * z);
        r[7] = a * x + b * (y * z);
        r[8] = 1.0 + b * (-y * y - x * x);
    }
}

/* The unit quaternion [x, y, z, w], w ≥ 0, of one row-major 3 × 3 matrix m by Shepperd's method:
 * the formula whose denominator is largest (the first of tr, m00, m11, m22 that is largest). */
static void quat_of(const double *m, double *q) {
    double tr = m[0] + m[4] + m[8], d[4] = {tr, m[0], m[4], m[8]};
    int k = 0;
    for (int c = 1; c < 4; c++)
        if (d[c] > d[k]) k = c;
    double radicand;
    if (k == 0) radicand = 1.0 + tr;
    else if (k == 1) radicand = ((1.0 + m[0]) - m[4]) - m[8];
    else if (k == 2) radicand = ((1.0 + m[4]) - m[0]) - m[8];
    else radicand = ((1.0 + m[8]) - m[0]) - m[4];
    double s = sqrt(radicand > 1e-300 ? radicand : 1e-300) * 2.0;
    double p0 = m[7] - m[5], p1 = m[2] - m[6], p2 = m[3] - m[1];  /* antisymmetric parts */
    double p3 = m[1] + m[3], p4 = m[2] + m[6], p5 = m[5] + m[7];  /* symmetric parts */
    if (k == 0) {
        q[0] = p0 / s; q[1] = p1 / s; q[2] = p2 / s; q[3] = 0.25 * s;
    } else if (k == 1) {
        q[0] = 0.25 * s; q[1] = p3 / s; q[2] = p4 / s; q[3] = p0 / s;
    } else if (k == 2) {
        q[0] = p3 / s; q[1] = 0.25 * s; q[2] = p5 / s; q[3] = p1 / s;
    } else {
        q[0] = p4 / s; q[1] = p5 / s; q[2] = 0.25 * s; q[3] = p2 / s;
    }
    double norm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double sign = q[3] < 0.0 ? -1.0 : 1.0;
    for (int c = 0; c < 4; c++) q[c] = sign * (q[c] / norm);
}

/* R (n, 3, 3) → q (n, 4) [x, y, z, w] with w ≥ 0 (gdn_core.so3.rotmat_to_quat). */
void rotmat_to_quat(const double *R, int64_t n, double *q) {
    for (int64_t i = 0; i < n; i++) quat_of(R + 9 * i, q + 4 * i);
}

/* SO(3) Log through the quaternion: θ = 2 atan2(|q_xyz|, w) ∈ [0, π], v = q_xyz θ / |q_xyz|
 * (θ / sin(θ/2) → 2 + θ²/12 near the identity) (gdn_core.so3.rotmat_to_rotvec). */
void rotmat_to_rotvec(const double *R, int64_t n, double *v) {
    for (int64_t i = 0; i < n; i++) {
        double q[4];
        quat_of(R + 9 * i, q);
        double s = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        double theta = 2.0 * atan2(s, q[3]);
        double scale = s < 1e-12 ? 2.0 + theta * theta / 12.0 : theta / s;
        for (int c = 0; c < 3; c++) v[3 * i + c] = q[c] * scale;
    }
}

/* The table's half-space cost and its joint gradient (gdn_core.table.table_cost_and_gradient):
 * T (B, 4, 4) row-major hand poses, normal (3,) and offset of the plane, margin, the hand-frame
 * hull vertices (V, 3), or (B, V, 3) when per_pose, and reach: no vertex lies farther than it
 * from the hand origin (a pose whose origin stands higher than margin + reach is skipped: 0). */
void table_terms(const double *T, int64_t B, const double *normal, double offset, double margin,
                 const double *vertices, int64_t V, int per_pose, double reach, double *cost,
                 double *grad) {
    const double n0 = normal[0], n1 = normal[1], n2 = normal[2];
    for (int64_t b = 0; b < B; b++) {
        const double *t = T + 16 * b;  /* rows: R in [0..2], [4..6], [8..10]; t in 3, 7, 11 */
        double *g = grad + 6 * b;
        cost[b] = 0.0;
        for (int c = 0; c < 6; c++) g[c] = 0.0;
        double lift = t[3] * n0 + t[7] * n1 + t[11] * n2 - offset;
        if (!(lift < margin + reach)) continue;
        /* heights in the hand frame: n·(R v + t) − offset = (Rᵀn)·v + lift */
        double h0 = t[0] * n0 + t[4] * n1 + t[8] * n2;
        double h1 = t[1] * n0 + t[5] * n1 + t[9] * n2;
        double h2 = t[2] * n0 + t[6] * n1 + t[10] * n2;
        const double *v = vertices + (per_pose ? 3 * V * b : 0);
        double c_b = 0.0, s0 = 0.0, s1 = 0.0, s2 = 0.0;
        int64_t active = 0;
        for (int64_t k = 0; k < V; k++) {
            double depth = margin - ((h0 * v[3 * k] + h1 * v[3 * k + 1] + h2 * v[3 * k + 2]) + lift);
            if (depth > 0.0) {
                c_b += depth;
                active++;
                s0 += v[3 * k];
                s1 += v[3 * k + 1];
                s2 += v[3 * k + 2];
            }
        }
        cost[b] = c_b;
        if (!active) continue;
        /* each active vertex pulls by −n; Σ (v − t) × (−n) = (R Σ v_hand) × (−n) */
        double l0 = t[0] * s0 + t[1] * s1 + t[2] * s2;
        double l1 = t[4] * s0 + t[5] * s1 + t[6] * s2;
        double l2 = t[8] * s0 + t[9] * s1 + t[10] * s2;
        double k = (double)active;
        g[0] = -k * n0;
        g[1] = -k * n1;
        g[2] = -k * n2;
        g[3] = l1 * -n2 - l2 * -n1;
        g[4] = l2 * -n0 - l0 * -n2;
        g[5] = l0 * -n1 - l1 * -n0;
    }
}

/* IGSO(3) angle quantiles ω = F_ε⁻¹(u) from the inverse-CDF table (gdn_core.igso3): bilinear in
 * u, geometric in ε between the rows of a grid uniform in log ε, ω ∝ ε below the grid. eps, u,
 * out (n,); eps_grid, log_grid (E,); u_grid (U,) ascending from 0 to 1; table (E, U). */
void igso3_quantiles(const double *eps, const double *u, int64_t n, const double *eps_grid,
                     const double *log_grid, int64_t E, const double *u_grid, int64_t U,
                     const double *table, double *out) {
    const double step = (log_grid[E - 1] - log_grid[0]) / (double)(E - 1);
    for (int64_t k = 0; k < n; k++) {
        if (!isfinite(eps[k]) || !isfinite(u[k])) { /* NaN out, never a cast of NaN */
            out[k] = NAN;
            continue;
        }
        /* j: the last knot ≤ u (a binary search), within [0, U − 2] */
        int64_t a = 0, b = U;
        while (a < b) {
            int64_t mid = a + (b - a) / 2;
            if (u_grid[mid] <= u[k]) a = mid + 1;
            else b = mid;
        }
        int64_t j = min64(max64(a - 1, 0), U - 2);
        double wu = (u[k] - u_grid[j]) / (u_grid[j + 1] - u_grid[j]);
        double e = eps[k] < eps_grid[0] ? eps_grid[0] : (eps[k] > eps_grid[E - 1] ? eps_grid[E - 1] : eps[k]);
        double log_eps = log(e);
        double knot = floor((log_eps - log_grid[0]) / step);
        int64_t i = knot < 0.0 ? 0 : (knot > (double)(E - 2) ? E - 2 : (int64_t)knot);
        double t = (log_eps - log_grid[i]) / (log_grid[i + 1] - log_grid[i]);
        t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
        const double *r0 = table + U * i, *r1 = table + U * (i + 1);
        double lo = r0[j] + wu * (r0[j + 1] - r0[j]);
        double up = r1[j] + wu * (r1[j + 1] - r1[j]);
        double below = (eps[k] < eps_grid[0] ? eps[k] : eps_grid[0]) / eps_grid[0];
        out[k] = pow(lo, 1.0 - t) * pow(up, t) * below;
    }
}

/* (d2, index) pairs: a comes before b when nearer, ties to the lower index. */
static inline int nearer(double da, int64_t ia, double db, int64_t ib) {
    return da < db || (da == db && ia < ib);
}

static inline void swap_pair(double *d, int64_t *idx, int64_t a, int64_t b) {
    double td = d[a];
    int64_t ti = idx[a];
    d[a] = d[b];
    idx[a] = idx[b];
    d[b] = td;
    idx[b] = ti;
}

/* Reorders the m pairs so that the first k < m are the k nearest (in any order): Hoare's
 * selection, O(m) expected. */
static void select_nearest(double *d, int64_t *idx, int64_t m, int64_t k) {
    int64_t lo = 0, hi = m - 1;
    while (lo < hi) {
        int64_t mid = lo + (hi - lo) / 2;
        double pd = d[mid];
        int64_t pi = idx[mid];
        int64_t i = lo, j = hi;
        while (i <= j) {
            while (nearer(d[i], idx[i], pd, pi)) i++;
            while (nearer(pd, pi, d[j], idx[j])) j--;
            if (i <= j) swap_pair(d, idx, i++, j--);
        }
        if (k - 1 <= j)
            hi = j;
        else if (k - 1 >= i)
            lo = i;
        else
            break;
    }
}

/* The learned evaluator's hand-frame crops (gdn_core.hand_crop): for each grasp g, the cloud
 * x (P, 3) in its hand frame (T_hand_frame[g], (4, 4)), relative to the grasp centre (z minus
 * centre_z); of the points inside the box [lo, hi] (that frame), the k nearest the centre,
 * nearest first, ties to the lower index → crop (n, k, 3) and count (n,) ≤ k (the slots past a
 * grasp's count are left as they are). d2 (P,), idx (P,): scratch. The points inside
 * are selected (O(P)) and only the k chosen sorted. */
void hand_crop_points(const double *x, int64_t P, const double *T, int64_t n, int64_t k,
                      const double *lo, const double *hi, double centre_z, double *crop,
                      int64_t *count, double *d2, int64_t *idx) {
    for (int64_t g = 0; g < n; g++) {
        const double *M = T + 16 * g;
        int64_t m = 0;
        for (int64_t j = 0; j < P; j++) {
            /* branch-free: whether a point is inside is a coin toss for the branch predictor,
             * so every point is written and the count advances only for those inside */
            const double *p = x + 3 * j;
            double px = M[0] * p[0] + M[1] * p[1] + M[2] * p[2] + M[3];
            double py = M[4] * p[0] + M[5] * p[1] + M[6] * p[2] + M[7];
            double pz = M[8] * p[0] + M[9] * p[1] + M[10] * p[2] + M[11] - centre_z;
            int inside = (px >= lo[0]) & (px <= hi[0]) & (py >= lo[1]) & (py <= hi[1]) &
                         (pz >= lo[2]) & (pz <= hi[2]);
            d2[m] = px * px + py * py + pz * pz;
            idx[m] = j;
            m += inside;
        }
        if (m > k) {
            select_nearest(d2, idx, m, k);
            m = k;
        }
        /* the chosen few, nearest first (insertion sort: m ≤ k) */
        for (int64_t a = 1; a < m; a++) {
            double da = d2[a];
            int64_t ia = idx[a], b = a;
            while (b > 0 && nearer(da, ia, d2[b - 1], idx[b - 1])) {
                d2[b] = d2[b - 1];
                idx[b] = idx[b - 1];
                b--;
            }
            d2[b] = da;
            idx[b] = ia;
        }
        double *c = crop + 3 * k * g;
        for (int64_t a = 0; a < m; a++) {
            const double *p = x + 3 * idx[a];
            c[3 * a] = M[0] * p[0] + M[1] * p[1] + M[2] * p[2] + M[3];
            c[3 * a + 1] = M[4] * p[0] + M[5] * p[1] + M[6] * p[2] + M[7];
            c[3 * a + 2] = M[8] * p[0] + M[9] * p[1] + M[10] * p[2] + M[11] - centre_z;
        }
        count[g] = m;
    }
}
