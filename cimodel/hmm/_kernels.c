/* Compiled per-frame recursions of the HMM engine (optional: cimodel.hmm.kernels falls back to PyTorch).
 *
 * Every function works on P independent (sequence, model) pairs in float64, C-contiguous buffers passed
 * as raw addresses (torch.Tensor.data_ptr()), and releases the GIL while it runs.
 *
 *   b      [P, T, K]  emission probabilities of each frame divided by the frame's best state (max 1)
 *   len    [P]        int64 true lengths (1..T)
 *   start  [M, K]     start probabilities; trans [M, K, K] (row = from-state); end [M, K] or 0 (any)
 *   model  [P]        int64 index of each pair's model in start/trans/end
 *
 * Forward: Rabiner's recursion normalised at every frame, alpha_t = (alpha_{t-1} A) * b_t / c_t, so
 * log P(x) = sum_t log c_t (+ the frame shifts, added by the caller). Exactness: rounding in the subnormal
 * range adds an absolute error of at most (K + 1) K u_min / c_t to the normalised alpha_t (u_min = 2^-1074),
 * which reaches the likelihood multiplied by the scaled backward variable beta_t (alpha_t . beta_t = 1).
 * The relative error of P(x) from underflow is therefore at most
 *     bound = sum_t (K + 1) K u_min max_i beta_t(i) / c_t,
 * and a pair whose bound exceeds `tol` (or that over/underflowed outright) is flagged for the exact
 * log-space recursion. The forward-only kernel first tries the cheaper bound of a lost value gaining at
 * most a factor 1 per frame (-sum log c <= limit) and runs the backward pass only when that fails.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define U_MIN 4.9406564584124654e-324

static inline double nan_to_ninf(double v) { return v != v ? -INFINITY : v; }

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__)
#define MULTIVERSION __attribute__((target_clones("avx2", "default")))
#else
#define MULTIVERSION
#endif

/* One pair's forward pass. alpha_out: [T, K] or NULL; ic: [T] scratch receives 1 / c_t. Returns the
 * log-likelihood (relative to the frame shifts), sets *c_end and *ok. */
MULTIVERSION
static double forward_one(int64_t L, int64_t K, const double *b, const double *start, const double *A,
                          const double *end, double *alpha_out, double *alpha, double *tmp, double *ic,
                          double *c_end, int *ok) {
    double s = 0.0;
    for (int64_t j = 0; j < K; j++) { alpha[j] = start[j] * b[j]; s += alpha[j]; }
    if (!(s > 0.0) || !isfinite(s)) { *ok = 0; return NAN; }
    double inv = 1.0 / s;
    ic[0] = inv;
    for (int64_t j = 0; j < K; j++) alpha[j] *= inv;
    if (alpha_out) memcpy(alpha_out, alpha, (size_t)K * sizeof(double));
    for (int64_t t = 1; t < L; t++) {
        const double *bt = b + t * K;
        const double a0 = alpha[0];
        for (int64_t j = 0; j < K; j++) tmp[j] = a0 * A[j];
        for (int64_t i = 1; i < K; i++) {
            const double a = alpha[i];
            const double *row = A + i * K;
            for (int64_t j = 0; j < K; j++) tmp[j] += a * row[j];
        }
        s = 0.0;
        for (int64_t j = 0; j < K; j++) { tmp[j] *= bt[j]; s += tmp[j]; }
        if (!(s > 0.0)) { *ok = 0; return NAN; }
        inv = 1.0 / s;
        ic[t] = inv;
        for (int64_t j = 0; j < K; j++) alpha[j] = tmp[j] * inv;
        if (alpha_out) memcpy(alpha_out + t * K, alpha, (size_t)K * sizeof(double));
    }
    double ll = 0.0;
    for (int64_t t = 0; t < L; t++) ll -= log(ic[t]);
    *c_end = 1.0;
    if (end) {
        s = 0.0;
        for (int64_t j = 0; j < K; j++) s += alpha[j] * end[j];
        if (!(s > 0.0)) { *ok = 0; return NAN; }
        *c_end = s; ll += log(s);
    }
    *ok = isfinite(ll);
    return ll;
}

/* Backward pass with the forward's factors: beta_{t-1}(i) = sum_j A_ij b_t(j) beta_t(j) / c_t. When gamma is
 * given it holds alpha [T, K] on entry and the posteriors on exit, and xi_acc [K, K] accumulates
 * sum_t alpha_{t-1}(i) w_t(j) (times A afterwards). Returns the underflow bound (inf or NaN: overflow). */
MULTIVERSION
static double backward_one(int64_t L, int64_t K, const double *b, const double *AT, const double *end,
                           double c_end, const double *ic, double *gamma, double *xi_acc, double *beta,
                           double *w) {
    double bound = 0.0;
    const double kk = (double)((K + 1) * K) * U_MIN;
    for (int64_t i = 0; i < K; i++) beta[i] = end ? end[i] / c_end : 1.0;
    for (int64_t t = L - 1; t >= 0; t--) {
        double mb = beta[0];
        for (int64_t i = 1; i < K; i++) mb = beta[i] > mb ? beta[i] : mb;
        bound += mb * ic[t];
        if (gamma) {
            double *g = gamma + t * K;
            for (int64_t i = 0; i < K; i++) g[i] *= beta[i];
        }
        if (t == 0) break;
        const double *bt = b + t * K;
        const double inv = ic[t];
        for (int64_t j = 0; j < K; j++) w[j] = bt[j] * beta[j] * inv;
        if (xi_acc) {
            const double *ap = gamma + (t - 1) * K; /* still alpha_{t-1} */
            for (int64_t i = 0; i < K; i++) {
                const double a = ap[i];
                double *row = xi_acc + i * K;
                for (int64_t j = 0; j < K; j++) row[j] += a * w[j];
            }
        }
        const double w0 = w[0];
        for (int64_t i = 0; i < K; i++) beta[i] = AT[i] * w0;
        for (int64_t j = 1; j < K; j++) {
            const double wj = w[j];
            const double *col = AT + j * K; /* A[:, j] */
            for (int64_t i = 0; i < K; i++) beta[i] += col[i] * wj;
        }
    }
    return bound * kk;
}

static void transpose(int64_t K, const double *A, double *AT) {
    for (int64_t i = 0; i < K; i++)
        for (int64_t j = 0; j < K; j++) AT[j * K + i] = A[i * K + j];
}

static PyObject *py_forward(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, pll, pflag;
    double limit, tol;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKKKdd", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend, &pll,
                          &pflag, &limit, &tol))
        return NULL;
    const double *b = (const double *)pb, *start = (const double *)pstart, *trans = (const double *)ptrans;
    const double *endp = (const double *)pend;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *ll = (double *)pll;
    int64_t *flag = (int64_t *)pflag;
    double *scratch = (double *)malloc(sizeof(double) * (size_t)(5 * K + K * K + T));
    if (!scratch) return PyErr_NoMemory();
    double *alpha = scratch, *tmp = scratch + K, *beta = scratch + 2 * K, *w = scratch + 3 * K;
    double *AT = scratch + 5 * K, *c = AT + K * K;
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const int64_t m = model[p], L = len[p];
        const double *A = trans + m * K * K, *end = endp ? endp + m * K : NULL, *bp = b + p * T * K;
        double c_end;
        int ok;
        double v = forward_one(L, K, bp, start + m * K, A, end, NULL, alpha, tmp, c, &c_end, &ok);
        ll[p] = v;
        if (!ok) { flag[p] = 1; continue; }
        double decay = -log(c[0]) - v; /* -(sum_{t>=1} log c_t + log c_end); c holds 1 / c_t */
        if (decay <= limit) { flag[p] = 0; continue; }
        transpose(K, A, AT);
        double bound = backward_one(L, K, bp, AT, end, c_end, c, NULL, NULL, beta, w);
        flag[p] = !(bound <= tol);
    }
    Py_END_ALLOW_THREADS
    free(scratch);
    Py_RETURN_NONE;
}

static PyObject *py_forward_backward(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, pgamma, pxi, pll, pflag;
    double tol;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKKKKKd", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend,
                          &pgamma, &pxi, &pll, &pflag, &tol))
        return NULL;
    const double *b = (const double *)pb, *start = (const double *)pstart, *trans = (const double *)ptrans;
    const double *endp = (const double *)pend;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *gamma = (double *)pgamma, *xi = (double *)pxi, *ll = (double *)pll;
    int64_t *flag = (int64_t *)pflag;
    double *scratch = (double *)malloc(sizeof(double) * (size_t)(5 * K + 2 * K * K + T));
    if (!scratch) return PyErr_NoMemory();
    double *alpha = scratch, *tmp = scratch + K, *beta = scratch + 2 * K, *w = scratch + 3 * K;
    double *AT = scratch + 5 * K, *xacc = AT + K * K, *c = xacc + K * K;
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const int64_t m = model[p], L = len[p];
        const double *A = trans + m * K * K, *end = endp ? endp + m * K : NULL, *bp = b + p * T * K;
        double *g = gamma + p * T * K, *xp = xi + p * K * K;
        double c_end;
        int ok;
        memset(g, 0, sizeof(double) * (size_t)(T * K));
        memset(xp, 0, sizeof(double) * (size_t)(K * K));
        double v = forward_one(L, K, bp, start + m * K, A, end, g, alpha, tmp, c, &c_end, &ok);
        ll[p] = v;
        if (!ok) { flag[p] = 1; continue; }
        transpose(K, A, AT);
        memset(xacc, 0, sizeof(double) * (size_t)(K * K));
        double bound = backward_one(L, K, bp, AT, end, c_end, c, g, xacc, beta, w);
        for (int64_t i = 0; i < K * K; i++) xp[i] = xacc[i] * A[i];
        flag[p] = !(bound <= tol);
    }
    Py_END_ALLOW_THREADS
    free(scratch);
    Py_RETURN_NONE;
}

/* Viterbi in log space: log_b [P, T, K]; log_start [M, K]; log_trans [M, K, K]; log_end [M, K] or 0.
 * path [P, T] int64 (-1 on padding), score [P]. Ties go to the lowest state index. */
static PyObject *py_viterbi(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, ppath, pscore;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKKK", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend, &ppath,
                          &pscore))
        return NULL;
    const double *lb = (const double *)pb, *ls = (const double *)pstart, *lt = (const double *)ptrans;
    const double *le = (const double *)pend;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    int64_t *path = (int64_t *)ppath;
    double *score = (double *)pscore;
    double *delta = (double *)malloc(sizeof(double) * (size_t)(2 * K));
    int32_t *psi = (int32_t *)malloc(sizeof(int32_t) * (size_t)(T * K));
    if (!delta || !psi) { free(delta); free(psi); return PyErr_NoMemory(); }
    double *nd = delta + K;
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const int64_t m = model[p], L = len[p];
        const double *A = lt + m * K * K, *bp = lb + p * T * K;
        for (int64_t j = 0; j < K; j++) delta[j] = ls[m * K + j] + nan_to_ninf(bp[j]);
        for (int64_t t = 1; t < L; t++) {
            for (int64_t j = 0; j < K; j++) {
                double best = -INFINITY;
                int32_t arg = 0;
                for (int64_t i = 0; i < K; i++) {
                    double v = delta[i] + A[i * K + j];
                    if (v > best) { best = v; arg = (int32_t)i; }
                }
                nd[j] = best + nan_to_ninf(bp[t * K + j]);
                psi[t * K + j] = arg;
            }
            memcpy(delta, nd, sizeof(double) * (size_t)K);
        }
        double best = -INFINITY;
        int64_t last = 0;
        for (int64_t j = 0; j < K; j++) {
            double v = delta[j] + (le ? le[m * K + j] : 0.0);
            if (v > best) { best = v; last = j; }
        }
        score[p] = best;
        int64_t *pp = path + p * T;
        for (int64_t t = L; t < T; t++) pp[t] = -1;
        pp[L - 1] = last;
        for (int64_t t = L - 1; t > 0; t--) pp[t - 1] = psi[t * K + pp[t]];
    }
    Py_END_ALLOW_THREADS
    free(delta);
    free(psi);
    Py_RETURN_NONE;
}


/* ---------------------------------------------------------------- exact log-space recursions (the fallback)
 * Inputs as the scaled ones but in log space: log_b [P, T, K], log_start [M, K], log_trans [M, K, K],
 * log_end [M, K] or 0. Exact however badly a sequence fits (no value is ever lost to underflow). */
static double logsumexp_add(const double *x, const double *y, int64_t K, int64_t stride) {
    /* log sum_i exp(x[i] + y[i * stride]); NaN terms count as -inf */
    double m = -INFINITY;
    for (int64_t i = 0; i < K; i++) { double v = x[i] + y[i * stride]; if (v > m) m = v; }
    if (m == -INFINITY) return -INFINITY;
    double s = 0.0;
    for (int64_t i = 0; i < K; i++) { double e = exp(x[i] + y[i * stride] - m); if (e == e) s += e; }
    return m + log(s);
}

/* log alpha lattice [L, K] of one pair into la; returns log P. */
static double forward_log_one(int64_t L, int64_t K, const double *lb, const double *ls, const double *lt,
                              const double *le, double *la) {
    for (int64_t j = 0; j < K; j++) la[j] = ls[j] + nan_to_ninf(lb[j]);
    for (int64_t t = 1; t < L; t++) {
        const double *prev = la + (t - 1) * K;
        double *cur = la + t * K;
        for (int64_t j = 0; j < K; j++) cur[j] = logsumexp_add(prev, lt + j, K, K) + nan_to_ninf(lb[t * K + j]);
    }
    const double *last = la + (L - 1) * K;
    if (!le) {
        double m = -INFINITY, s = 0.0;
        for (int64_t j = 0; j < K; j++) if (last[j] > m) m = last[j];
        if (m == -INFINITY) return -INFINITY;
        for (int64_t j = 0; j < K; j++) s += exp(last[j] - m);
        return m + log(s);
    }
    return logsumexp_add(last, le, K, 1);
}

static PyObject *py_forward_log(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, pll;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKK", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend, &pll))
        return NULL;
    const double *lb = (const double *)pb, *ls = (const double *)pstart, *lt = (const double *)ptrans;
    const double *le = (const double *)pend;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *ll = (double *)pll;
    double *la = (double *)malloc(sizeof(double) * (size_t)(T * K));
    if (!la) return PyErr_NoMemory();
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const int64_t m = model[p];
        ll[p] = forward_log_one(len[p], K, lb + p * T * K, ls + m * K, lt + m * K * K, le ? le + m * K : NULL, la);
    }
    Py_END_ALLOW_THREADS
    free(la);
    Py_RETURN_NONE;
}

static PyObject *py_forward_backward_log(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, pgamma, pxi, pll;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKKKK", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend,
                          &pgamma, &pxi, &pll))
        return NULL;
    const double *lb = (const double *)pb, *ls = (const double *)pstart, *lt = (const double *)ptrans;
    const double *le = (const double *)pend;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *gamma = (double *)pgamma, *xi = (double *)pxi, *ll = (double *)pll;
    double *la = (double *)malloc(sizeof(double) * (size_t)(T * K + 3 * K));
    if (!la) return PyErr_NoMemory();
    double *lbeta = la + T * K, *nb = lbeta + K, *v = nb + K;
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const int64_t m = model[p], L = len[p];
        const double *lbp = lb + p * T * K, *A = lt + m * K * K, *end = le ? le + m * K : NULL;
        double *g = gamma + p * T * K, *xp = xi + p * K * K;
        memset(g, 0, sizeof(double) * (size_t)(T * K));
        memset(xp, 0, sizeof(double) * (size_t)(K * K));
        const double total = forward_log_one(L, K, lbp, ls + m * K, A, end, la);
        ll[p] = total;
        if (!isfinite(total)) continue;
        for (int64_t i = 0; i < K; i++) lbeta[i] = end ? end[i] : 0.0;
        for (int64_t t = L - 1; t >= 0; t--) {
            for (int64_t i = 0; i < K; i++) {
                const double e = exp(la[t * K + i] + lbeta[i] - total);
                g[t * K + i] = e == e ? e : 0.0;
            }
            if (t == 0) break;
            for (int64_t j = 0; j < K; j++) v[j] = nan_to_ninf(lbp[t * K + j]) + lbeta[j];
            const double *ap = la + (t - 1) * K;
            for (int64_t i = 0; i < K; i++) {
                if (ap[i] == -INFINITY) continue;
                for (int64_t j = 0; j < K; j++) {
                    const double e = exp(ap[i] + A[i * K + j] + v[j] - total);
                    if (e == e) xp[i * K + j] += e;
                }
            }
            for (int64_t i = 0; i < K; i++) nb[i] = logsumexp_add(A + i * K, v, K, 1);
            memcpy(lbeta, nb, sizeof(double) * (size_t)K);
        }
    }
    Py_END_ALLOW_THREADS
    free(la);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"forward", py_forward, METH_VARARGS, "Scaled forward pass of P pairs with an underflow bound."},
    {"forward_backward", py_forward_backward, METH_VARARGS, "Scaled forward-backward posteriors of P pairs."},
    {"viterbi", py_viterbi, METH_VARARGS, "Log-space Viterbi decoding of P pairs."},
    {"forward_log", py_forward_log, METH_VARARGS, "Exact log-space forward pass of P pairs."},
    {"forward_backward_log", py_forward_backward_log, METH_VARARGS, "Exact log-space posteriors of P pairs."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels", "Compiled HMM recursions.", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
