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
 * Forward: Rabiner's recursion alpha_t = (alpha_{t-1} A) * b_t, rescaled by its sum c_t whenever that falls
 * below 2^-64 (ic_t = 1 / c_t there, 1 elsewhere), so log P(x) = sum log c_t + log(final mass) (+ the frame
 * shifts). Exactness: rounding in the subnormal range adds an absolute error of at most (K + 1) K u_min ic_t to
 * the scaled alpha_t (u_min = 2^-1074), which reaches the likelihood multiplied by the scaled backward variable
 * beta_t (alpha_t . beta_t = 1). The relative error of P(x) from underflow is therefore at most
 *     bound = sum_t (K + 1) K u_min max_i beta_t(i) ic_t,
 * and a pair whose bound exceeds `tol` (or that over/underflowed outright: a mass below the smallest normal
 * number) is flagged for the exact log-space recursion. The forward-only kernels first try two bounds that
 * need no backward pass (forward_pair) and run it only when both fail.
 *
 * Transitions are stored with the range of non-zero entries of every row and column, so a left-right (Bakis)
 * model costs (band + 1) K per frame instead of K^2; skipped entries are exact zeros, so the sums are the
 * same as the dense ones.
 *
 * The fused Gaussian kernels (gauss_score, gauss_score_lanes, gauss_estep) also compute the emission
 * densities from the frames (difference form: -(D log 2 pi + log|Sigma_k| + |L_k^-1 (x - mu_k)|^2) / 2),
 * so scoring or an E-step is one call: no padded [P, T, K] tensor, no Python per pair.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define U_MIN 4.9406564584124654e-324
#define LOG_2PI 1.8378770664093453
#define EPS64 2.220446049250313e-16
#define LOG2E 1.4426950408889634 /* log2 e: the four-lane scoring's unit of log densities */

static inline double nan_to_ninf(double v) { return v != v ? -INFINITY : v; }

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__) && __GNUC__ >= 11
#define MULTIVERSION __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#elif defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__)
#define MULTIVERSION __attribute__((target_clones("avx2", "default")))
#else
#define MULTIVERSION
#endif

/* Largest decay (nats) of the normalised forward mass after the first frame for which the cheap bound vouches
 * for a pair of L frames (cimodel.hmm.scaled.loss_limit). */
static inline double loss_limit(int64_t L, int64_t K) {
    return -log(DBL_MIN) + log(EPS64) - log((double)L * (double)(K + 1));
}

/* exp(x) for x <= 0 (NaN stays NaN), branch-free so loops over it vectorise: Cody-Waite reduction
 * x = n ln 2 + r, |r| <= ln 2 / 2, a degree-11 polynomial of exp(r) and 2^n. The polynomial is the Chebyshev fit of
 * exp on [-1.0001 ln 2 / 2, 1.0001 ln 2 / 2] (mpmath.chebyfit at 50 digits, coefficients rounded to double): its
 * approximation error is 3.2e-18, below a fortieth of an ulp, and in double Horner arithmetic it stays within
 * 1 ulp of exp(r) (two fewer steps than the degree-13 Taylor polynomial with the same accuracy). Results below
 * the smallest normal number DBL_MIN are flushed to zero (x < log DBL_MIN): an absolute error below DBL_MIN,
 * which the underflow bounds count (underflow_unit). */
#define EXP_FLUSH_BELOW -708.3964185322641
/* exp(r) ~ p(r): the leading coefficients c11, c10 (they start the Horner scheme), then c9 down to c0. */
#define EXP_C11 2.5110049204818658e-08
#define EXP_C10 2.763265472252779e-07
#define EXP_POLY(STEP) STEP(2.755724088722987e-06) STEP(2.4801485441561313e-05) STEP(0.00019841269890076403) \
    STEP(0.0013888888952352863) STEP(0.008333333333319589) STEP(0.04166666666648795) STEP(0.1666666666666668) \
    STEP(0.5000000000000019) STEP(1.0) STEP(1.0)
static inline double exp_nonpos(double x) {
    const double shifter = 6755399441055744.0; /* 1.5 * 2^52: adding it rounds to an integer */
    const int small = x < EXP_FLUSH_BELOW;
    x = small ? 0.0 : x;
    double kd = x * 1.4426950408889634 + shifter;
    double n = kd - shifter;
    double r = x - n * 6.93147180369123816490e-01; /* ln 2 high part: n * hi is exact */
    r = r - n * 1.90821492927058770002e-10;
    double p = r * EXP_C11 + EXP_C10;
#define EXP_STEP(c) p = p * r + (c);
    EXP_POLY(EXP_STEP)
#undef EXP_STEP
    int64_t kb, sb;
    memcpy(&kb, &kd, sizeof kb);
    memcpy(&sb, &shifter, sizeof sb);
    int64_t e = (kb - sb + 1023) << 52; /* 2^n, n in [-1022, 0] */
    double sc;
    memcpy(&sc, &e, sizeof sc);
    return small ? 0.0 : p * sc;
}

/* Whether every one of the n values is finite: an integer test of the exponent bits (all ones: NaN or Inf), which
 * vectorises (a floating-point sum of x - x, the same test, is one serial chain of additions). */
MULTIVERSION
static int all_finite(const double *x, int64_t n) {
    const uint64_t exponent = 0x7ff0000000000000ULL;
    uint64_t bad = 0;
    for (int64_t i = 0; i < n; i++) {
        uint64_t u;
        memcpy(&u, x + i, sizeof u);
        bad |= (u & exponent) == exponent;
    }
    return !bad;
}

/* The largest absolute error underflow adds to the scaled forward variables of one frame (their mass <= 1): K + 1
 * roundings in the subnormal range per state, and K densities flushed to zero (exp_nonpos). */
static inline double underflow_unit(int64_t K) { return (double)((K + 1) * K) * U_MIN + 2.0 * (double)K * DBL_MIN; }

/* ------------------------------------------------------------------------------------------- the chains */
/* One model's Markov chain, padded to KP states (KP = 2, or a multiple of 4) with exact zeros, so that every
 * per-frame step is a fixed number of vector operations. Emission probabilities and posteriors of the chains
 * are [T, KP] buffers (zero in the padding). */
#pragma GCC diagnostic ignored "-Wpsabi" /* vector arguments of always-inlined helpers only */
typedef double v2 __attribute__((vector_size(16)));
typedef double v4 __attribute__((vector_size(32)));

/* Four lanes of AVX2's native width (comparisons and selections of wider vectors are split into scalar code). */
typedef long long evi __attribute__((vector_size(32)));
typedef unsigned long long evu __attribute__((vector_size(32)));
typedef v4 ev;
#define EL 4

static inline __attribute__((always_inline)) ev esel(evi mask, ev a, ev b) { return (ev)((mask & (evi)a) | (~mask & (evi)b)); }

/* exp_nonpos on four lanes (the same operations: the same results). */
static inline __attribute__((always_inline)) ev exp_ev(ev x) {
    const double shifter = 6755399441055744.0;
    int64_t sbits;
    memcpy(&sbits, &shifter, sizeof sbits);
    const evi small = x < EXP_FLUSH_BELOW;
    x = esel(small, (ev){0}, x);
    const ev kd = x * 1.4426950408889634 + shifter;
    const ev n = kd - shifter;
    ev r = x - n * 6.93147180369123816490e-01;
    r = r - n * 1.90821492927058770002e-10;
    ev p = r * EXP_C11 + EXP_C10;
#define EXP_STEP(c) p = p * r + (c);
    EXP_POLY(EXP_STEP)
#undef EXP_STEP
    const ev sc = (ev)(((evi)kd - sbits + 1023) << 52);
    return esel(small, (ev){0}, p * sc);
}


typedef struct {
    int64_t K, KP;
    const double *start, *A, *AT, *fin;     /* padded [KP], [KP, KP], [KP, KP] (A^T), [KP]: end, or 1 (any) */
    const double *lstart, *lA, *lend;       /* unpadded logs [K], [K, K], [K] or NULL, for the exact fallback */
    int has_end;
    double rho; /* max over columns of A of max / min entry (inf when A has a zero): see forward_pair */
} chain_t;

typedef struct {
    int64_t M, K, KP;
    double *buf;
    chain_t *c;
} chains_t;

static inline int64_t padded_states(int64_t K) { return K <= 2 ? 2 : (K + 3) / 4 * 4; }

static void chains_free(chains_t *s) {
    free(s->buf);
    free(s->c);
}

/* Chains of M models from probabilities (is_log = 0) or log-probabilities (is_log = 1); end may be NULL. */
static int chains_build(chains_t *s, int64_t M, int64_t K, const double *start, const double *trans,
                        const double *end, int is_log) {
    const int64_t KP = padded_states(K), per = 2 * KP + 2 * KP * KP + 2 * K + K * K;
    s->M = M; s->K = K; s->KP = KP;
    s->buf = (double *)calloc((size_t)(M * per), sizeof(double));
    s->c = (chain_t *)malloc(sizeof(chain_t) * (size_t)(M ? M : 1));
    if (!s->buf || !s->c) { chains_free(s); return 0; }
    for (int64_t m = 0; m < M; m++) {
        double *ps = s->buf + m * per, *pf = ps + KP, *pA = pf + KP, *AT = pA + KP * KP, *ls = AT + KP * KP;
        double *le = ls + K, *lA = le + K;
        const double *st = start + m * K, *tr = trans + m * K * K, *en = end ? end + m * K : NULL;
        for (int64_t j = 0; j < K; j++) {
            ps[j] = is_log ? exp(st[j]) : st[j];
            ls[j] = is_log ? st[j] : log(st[j]);
            pf[j] = en ? (is_log ? exp(en[j]) : en[j]) : 1.0;
            if (en) le[j] = is_log ? en[j] : log(en[j]);
        }
        for (int64_t i = 0; i < K; i++)
            for (int64_t j = 0; j < K; j++) {
                const double v = tr[i * K + j];
                pA[i * KP + j] = is_log ? exp(v) : v;
                AT[j * KP + i] = pA[i * KP + j];
                lA[i * K + j] = is_log ? v : log(v);
            }
        chain_t *c = s->c + m;
        double rho = 1.0;
        for (int64_t i = 0; i < K; i++) {
            double lo = INFINITY, hi = 0.0;
            for (int64_t j = 0; j < K; j++) {
                const double a = pA[j * KP + i];
                lo = a < lo ? a : lo;
                hi = a > hi ? a : hi;
            }
            const double r = lo > 0.0 ? hi / lo : INFINITY;
            rho = r > rho || r != r ? r : rho;
        }
        c->rho = rho;
        c->K = K; c->KP = KP;
        c->start = ps; c->fin = pf; c->A = pA; c->AT = AT;
        c->lstart = ls; c->lA = lA; c->lend = en ? le : NULL; c->has_end = en != NULL;
    }
    return 1;
}

/* Rescale the forward variables when their mass falls below 2^-64 (every factor is at most 1: nothing can
 * overflow in between, and the rescaling's division stays off the per-frame dependency chain). */
#define RESCALE_BELOW 5.421010862427522e-20
/* ANY = whether any of the W lanes of the mask M (vector type VT) is set. The mask is read back through memory:
 * extracting its lanes one by one costs more vector operations than a frame's whole rescaling test. */
#define ANY_LANE(ANY, M, VT, W)                                                                                        \
    do {                                                                                                               \
        volatile VT m_ = (M);                                                                                          \
        long long a_ = 0;                                                                                              \
        for (int l_ = 0; l_ < (W); l_++) a_ |= m_[l_];                                                                 \
        (ANY) = a_ != 0;                                                                                               \
    } while (0)

/* The forward and backward passes of one pair on the padded chain, for a vector type VT of W lanes and NV
 * vectors per state vector (NA partial sums for the transition product). Scratch pointers al, acc (NV and
 * NA * NV vectors) are local arrays in the fixed-size instances, so the vectors stay in registers.
 *
 * forward: alpha_t = (A^T alpha_{t-1}) * b_t, divided by its sum s_t when s_t < RESCALE_BELOW (ic[t] = 1 / s_t,
 *   else 1); frame 0 is always normalised. Returns log P relative to the frame shifts, *l0 = log s_0,
 *   *c_end = the final mass sum_j alpha_{T-1}(j) end_j, *smin = min_t s_t; *ok = 0 when a rescaled mass is below
 *   the smallest normal number or the result is not finite. alpha_out [T, KP] (or NULL) receives the alpha-hat.
 * backward: beta_{T-1} = end / c_end, beta_{t-1}(i) = sum_j A_ij b_t(j) beta_t(j) ic[t] (alpha_t . beta_t = 1),
 *   returning the underflow bound sum_t (K + 1) K u_min max_i beta_t(i) ic[t]; gamma (holding alpha-hat on
 *   entry) receives the posteriors, xacc [KP, KP] accumulates alpha_{t-1}(i) w_t(j) (times A afterwards). */
#define DEFINE_CHAIN_IMPL(VT, W)                                                                                   \
    static inline __attribute__((always_inline)) VT load_##VT(const double *p) {                                   \
        VT v; memcpy(&v, p, sizeof v); return v;                                                                   \
    }                                                                                                              \
    static inline __attribute__((always_inline)) double hsum_##VT(const VT *x, int64_t NV) {                       \
        VT s = x[0];                                                                                               \
        for (int64_t v = 1; v < NV; v++) s += x[v];                                                                \
        double r = 0.0;                                                                                            \
        for (int l = 0; l < W; l++) r += s[l];                                                                     \
        return r;                                                                                                  \
    }                                                                                                              \
    static inline __attribute__((always_inline)) double forward_impl_##VT(                                         \
        int64_t L, const chain_t *ch, const double *b, double *alpha_out, double *ic, double *l0, double *c_end,   \
        double *smin, int *ok, const int64_t NV, const int64_t NA, VT *al, VT *acc) {                              \
        const int64_t KP = NV * W;                                                                                 \
        const double *A = ch->A;                                                                                   \
        for (int64_t v = 0; v < NV; v++) al[v] = load_##VT(ch->start + v * W) * load_##VT(b + v * W);              \
        double s = hsum_##VT(al, NV);                                                                              \
        if (!(s >= DBL_MIN) || !(s <= DBL_MAX)) { *ok = 0; return NAN; }                                           \
        double inv = 1.0 / s;                                                                                      \
        ic[0] = inv;                                                                                               \
        for (int64_t v = 0; v < NV; v++) al[v] *= inv;                                                             \
        if (alpha_out) memcpy(alpha_out, al, sizeof(double) * (size_t)KP);                                         \
        double lacc = log(s), sm = s;                                                                              \
        *l0 = lacc;                                                                                                \
        for (int64_t t = 1; t < L; t++) {                                                                          \
            for (int64_t q = 0; q < NA * NV; q++) acc[q] = (VT){0};                                                \
            _Pragma("GCC unroll 16")                                                                               \
            for (int64_t i = 0; i < KP; i++) { /* padded rows of A are zero */                                     \
                const double a = al[i / W][i % W];                                                                 \
                VT *ac = acc + (i % NA) * NV;                                                                      \
                const double *row = A + i * KP;                                                                    \
                for (int64_t v = 0; v < NV; v++) ac[v] += a * load_##VT(row + v * W);                              \
            }                                                                                                      \
            for (int64_t q = 1; q < NA; q++)                                                                       \
                for (int64_t v = 0; v < NV; v++) acc[v] += acc[q * NV + v];                                        \
            const double *bt = b + t * KP;                                                                         \
            for (int64_t v = 0; v < NV; v++) al[v] = acc[v] * load_##VT(bt + v * W);                              \
            s = hsum_##VT(al, NV);                                                                                 \
            sm = s < sm ? s : sm;                                                                                  \
            if (s < RESCALE_BELOW) {                                                                               \
                if (!(s >= DBL_MIN)) { *ok = 0; return NAN; }                                                      \
                inv = 1.0 / s;                                                                                     \
                for (int64_t v = 0; v < NV; v++) al[v] *= inv;                                                     \
                ic[t] = inv;                                                                                       \
                lacc += log(s);                                                                                    \
            } else {                                                                                               \
                ic[t] = 1.0;                                                                                       \
            }                                                                                                      \
            if (alpha_out) memcpy(alpha_out + t * KP, al, sizeof(double) * (size_t)KP);                            \
        }                                                                                                          \
        for (int64_t v = 0; v < NV; v++) acc[v] = al[v] * load_##VT(ch->fin + v * W);                              \
        s = hsum_##VT(acc, NV);                                                                                    \
        if (!(s > 0.0)) { *ok = 0; return NAN; }                                                                   \
        *c_end = s;                                                                                                \
        *smin = sm;                                                                                                \
        lacc += log(s);                                                                                            \
        *ok = isfinite(lacc);                                                                                      \
        return lacc;                                                                                               \
    }                                                                                                              \
    static inline __attribute__((always_inline)) double backward_impl_##VT(                                        \
        int64_t L, const chain_t *ch, const double *b, double c_end, const double *ic, double *gamma, double *xacc, \
        const int64_t NV, const int64_t NA, VT *be, VT *acc) {                                                     \
        const int64_t KP = NV * W, K = ch->K;                                                                      \
        const double *AT = ch->AT;                                                                                 \
        const double kk = underflow_unit(K);                                                                       \
        double bound = 0.0;                                                                                        \
        const double ie = 1.0 / c_end;                                                                             \
        for (int64_t v = 0; v < NV; v++) be[v] = load_##VT(ch->fin + v * W) * ie;                                  \
        for (int64_t t = L - 1; t >= 0; t--) {                                                                     \
            double mb = be[0][0];                                                                                  \
            for (int64_t v = 0; v < NV; v++)                                                                       \
                for (int l = 0; l < W; l++) mb = be[v][l] > mb ? be[v][l] : mb;                                    \
            bound += mb * ic[t];                                                                                   \
            if (gamma) {                                                                                           \
                double *g = gamma + t * KP;                                                                        \
                for (int64_t v = 0; v < NV; v++) {                                                                 \
                    VT gv = load_##VT(g + v * W) * be[v];                                                          \
                    memcpy(g + v * W, &gv, sizeof gv);                                                             \
                }                                                                                                  \
            }                                                                                                      \
            if (t == 0) break;                                                                                     \
            const double *bt = b + t * KP;                                                                         \
            const double it = ic[t];                                                                               \
            for (int64_t v = 0; v < NV; v++) be[v] = be[v] * (load_##VT(bt + v * W) * it); /* w_t */               \
            if (xacc) {                                                                                            \
                const double *ap = gamma + (t - 1) * KP; /* still alpha_{t-1} */                                   \
                for (int64_t i = 0; i < K; i++) {                                                                  \
                    double *row = xacc + i * KP;                                                                   \
                    const double a = ap[i];                                                                        \
                    for (int64_t v = 0; v < NV; v++) {                                                             \
                        VT r = load_##VT(row + v * W) + a * be[v];                                                 \
                        memcpy(row + v * W, &r, sizeof r);                                                         \
                    }                                                                                              \
                }                                                                                                  \
            }                                                                                                      \
            for (int64_t q = 0; q < NA * NV; q++) acc[q] = (VT){0};                                                \
            _Pragma("GCC unroll 16")                                                                               \
            for (int64_t j = 0; j < KP; j++) {                                                                     \
                const double wj = be[j / W][j % W];                                                                \
                VT *ac = acc + (j % NA) * NV;                                                                      \
                const double *col = AT + j * KP;                                                                   \
                for (int64_t v = 0; v < NV; v++) ac[v] += wj * load_##VT(col + v * W);                             \
            }                                                                                                      \
            for (int64_t q = 1; q < NA; q++)                                                                       \
                for (int64_t v = 0; v < NV; v++) acc[v] += acc[q * NV + v];                                        \
            for (int64_t v = 0; v < NV; v++) be[v] = acc[v];                                                       \
        }                                                                                                          \
        return bound * kk;                                                                                         \
    }

DEFINE_CHAIN_IMPL(v2, 2)
DEFINE_CHAIN_IMPL(v4, 4)

/* Fixed-size instances (the vectors live in registers) and one for any size (vectors in scratch memory). */
#define DEFINE_CHAIN(NAME, VT, NV, NA)                                                                             \
    MULTIVERSION static double forward_##NAME(int64_t L, const chain_t *ch, const double *b, double *alpha_out,   \
                                              double *ic, double *l0, double *c_end, double *smin, int *ok) {      \
        VT al[NV], acc[NA * NV];                                                                                   \
        return forward_impl_##VT(L, ch, b, alpha_out, ic, l0, c_end, smin, ok, NV, NA, al, acc);                   \
    }                                                                                                              \
    MULTIVERSION static double backward_##NAME(int64_t L, const chain_t *ch, const double *b, double c_end,       \
                                               const double *ic, double *gamma, double *xacc) {                    \
        VT be[NV], acc[NA * NV];                                                                                   \
        return backward_impl_##VT(L, ch, b, c_end, ic, gamma, xacc, NV, NA, be, acc);                              \
    }
DEFINE_CHAIN(k2, v2, 1, 1)
DEFINE_CHAIN(k4, v4, 1, 2)
DEFINE_CHAIN(k8, v4, 2, 2)
DEFINE_CHAIN(k12, v4, 3, 2)
DEFINE_CHAIN(k16, v4, 4, 1)

MULTIVERSION static double forward_kn(int64_t L, const chain_t *ch, const double *b, double *alpha_out, double *ic,
                                      double *l0, double *c_end, double *smin, int *ok, v4 *scratch) {
    const int64_t NV = ch->KP / 4;
    return forward_impl_v4(L, ch, b, alpha_out, ic, l0, c_end, smin, ok, NV, 1, scratch, scratch + NV);
}

MULTIVERSION static double backward_kn(int64_t L, const chain_t *ch, const double *b, double c_end,
                                       const double *ic, double *gamma, double *xacc, v4 *scratch) {
    const int64_t NV = ch->KP / 4;
    return backward_impl_v4(L, ch, b, c_end, ic, gamma, xacc, NV, 1, scratch, scratch + NV);
}

/* Scratch vectors of the any-size instances. */
static inline int64_t chain_work(int64_t KP) { return KP <= 16 ? 0 : 2 * (KP / 4); }

/* The forward pass of one pair (see DEFINE_CHAIN_IMPL); work: chain_work(KP) v4 vectors. */
static double forward_one(int64_t L, const chain_t *ch, const double *b, double *alpha_out, double *ic, double *l0,
                          double *c_end, double *smin, int *ok, v4 *work) {
    switch (ch->KP) {
    case 2: return forward_k2(L, ch, b, alpha_out, ic, l0, c_end, smin, ok);
    case 4: return forward_k4(L, ch, b, alpha_out, ic, l0, c_end, smin, ok);
    case 8: return forward_k8(L, ch, b, alpha_out, ic, l0, c_end, smin, ok);
    case 12: return forward_k12(L, ch, b, alpha_out, ic, l0, c_end, smin, ok);
    case 16: return forward_k16(L, ch, b, alpha_out, ic, l0, c_end, smin, ok);
    default: return forward_kn(L, ch, b, alpha_out, ic, l0, c_end, smin, ok, work);
    }
}

/* The backward pass of one pair with its underflow bound (see DEFINE_CHAIN_IMPL). */
static double backward_one(int64_t L, const chain_t *ch, const double *b, double c_end, const double *ic,
                           double *gamma, double *xacc, v4 *work) {
    switch (ch->KP) {
    case 2: return backward_k2(L, ch, b, c_end, ic, gamma, xacc);
    case 4: return backward_k4(L, ch, b, c_end, ic, gamma, xacc);
    case 8: return backward_k8(L, ch, b, c_end, ic, gamma, xacc);
    case 12: return backward_k12(L, ch, b, c_end, ic, gamma, xacc);
    case 16: return backward_k16(L, ch, b, c_end, ic, gamma, xacc);
    default: return backward_kn(L, ch, b, c_end, ic, gamma, xacc, work);
    }
}

/* ---------------------------------------------------------------- exact log-space recursions (the fallback)
 * Inputs as the scaled ones but in log space: log_b [T, K] of the pair, the chain's logs. Exact however badly a
 * sequence fits (no value is ever lost to underflow). NaN densities count as zero (-inf). */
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

/* Exact posteriors of one pair: gamma [T, K] and xi [K, K] (zeroed here, left zero when log P is not finite);
 * la: [L, K] scratch; lbeta, nb, v: [K] scratch each. Returns log P. */
static double fb_log_one(int64_t L, int64_t T, int64_t K, const double *lbp, const double *ls, const double *A,
                         const double *end, double *g, double *xp, double *la, double *lbeta, double *nb,
                         double *v) {
    memset(g, 0, sizeof(double) * (size_t)(T * K));
    memset(xp, 0, sizeof(double) * (size_t)(K * K));
    const double total = forward_log_one(L, K, lbp, ls, A, end, la);
    if (!isfinite(total)) return total;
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
    return total;
}

/* ------------------------------------------------------------------------- Gaussian emission densities */
/* M models' Gaussian states: variances [M, K, D] (full = 0) or Cholesky factors [M, K, D, D] (full = 1). */
typedef struct {
    int64_t M, K, D;
    int full;
    const double *mean, *chol;
    double *buf; /* hp [M, K, D] = 0.5 / var (diag) or idg = 1 / L_dd (full); g [M, K] log normalisers */
    double *hp, *g;
} gauss_t;

static int gauss_build(gauss_t *s, int64_t M, int64_t K, int64_t D, const double *mean, const double *cov,
                       int full) {
    s->M = M; s->K = K; s->D = D; s->full = full; s->mean = mean; s->chol = full ? cov : NULL;
    s->buf = (double *)malloc(sizeof(double) * (size_t)(M * K * (D + 1)));
    if (!s->buf) return 0;
    s->hp = s->buf;
    s->g = s->buf + M * K * D;
    for (int64_t mk = 0; mk < M * K; mk++) {
        double logdet = 0.0;
        for (int64_t d = 0; d < D; d++) {
            if (full) {
                const double l = cov[mk * D * D + d * D + d];
                s->hp[mk * D + d] = 1.0 / l;
                logdet += 2.0 * log(l);
            } else {
                const double v = cov[mk * D + d];
                s->hp[mk * D + d] = 0.5 / v;
                logdet += log(v);
            }
        }
        s->g[mk] = -0.5 * ((double)D * LOG_2PI + logdet);
    }
    return 1;
}

#define CH 128 /* frames per chunk of the emission computation (vectorised over frames) */

/* Scratch doubles of gauss_emissions. */
static inline int64_t emission_work(int64_t D, int64_t K) { return CH * (2 * D + K + 1); }

/* Log densities log_b [L, K] of the frames x [L, D] under model m (frames and means centred on c [D] when c is
 * given; logb may be NULL), the frame-shifted probabilities b = exp(log_b - max_k log_b) [L, KP] (zero-padded
 * to the chain's KP states), and the sum of the shifts.
 * NaN densities (an expansion that overflowed far from every state) count as zero; a frame where every
 * density is zero gets the shift 0 (and zero probabilities: the pair is then recomputed exactly). */
MULTIVERSION
static double gauss_emissions(int64_t L, const double *x, const double *c, const gauss_t *gs, int64_t m,
                              double *logb, double *b, int64_t KP, double *work) {
    const int64_t K = gs->K, D = gs->D;
    const double *mean = gs->mean + m * K * D, *hp = gs->hp + m * K * D, *g = gs->g + m * K;
    const double *chol = gs->full ? gs->chol + m * K * D * D : NULL;
    double *xT = work, *z = xT + D * CH, *lb = z + D * CH, *mx = lb + K * CH;
    double shift = 0.0;
    for (int64_t t0 = 0; t0 < L; t0 += CH) {
        const int64_t n = L - t0 < CH ? L - t0 : CH;
        const double *xs = x + t0 * D;
        for (int64_t d = 0; d < D; d++) {
            const double cd = c ? c[d] : 0.0;
            double *xd = xT + d * CH;
            for (int64_t t = 0; t < n; t++) xd[t] = xs[t * D + d] - cd;
        }
        for (int64_t k = 0; k < K; k++) {
            double *acc = lb + k * CH;
            const double *mu = mean + k * D, *h = hp + k * D;
            for (int64_t t = 0; t < n; t++) acc[t] = 0.0;
            if (!chol) {
                for (int64_t d = 0; d < D; d++) {
                    const double md = mu[d] - (c ? c[d] : 0.0), hd = h[d];
                    const double *xd = xT + d * CH;
                    for (int64_t t = 0; t < n; t++) { const double e = xd[t] - md; acc[t] += hd * e * e; }
                }
                for (int64_t t = 0; t < n; t++) { const double v = g[k] - acc[t]; acc[t] = v != v ? -INFINITY : v; }
            } else {
                const double *Lk = chol + k * D * D;
                for (int64_t i = 0; i < D; i++) {
                    double *zi = z + i * CH;
                    const double mi = mu[i] - (c ? c[i] : 0.0), id = h[i];
                    const double *xi = xT + i * CH;
                    for (int64_t t = 0; t < n; t++) zi[t] = xi[t] - mi;
                    for (int64_t j = 0; j < i; j++) {
                        const double l = Lk[i * D + j];
                        const double *zj = z + j * CH;
                        for (int64_t t = 0; t < n; t++) zi[t] -= l * zj[t];
                    }
                    for (int64_t t = 0; t < n; t++) { zi[t] *= id; acc[t] += zi[t] * zi[t]; }
                }
                for (int64_t t = 0; t < n; t++) {
                    const double v = g[k] - 0.5 * acc[t];
                    acc[t] = v != v ? -INFINITY : v;
                }
            }
        }
        for (int64_t t = 0; t < n; t++) mx[t] = lb[t];
        for (int64_t k = 1; k < K; k++) {
            const double *acc = lb + k * CH;
            for (int64_t t = 0; t < n; t++) mx[t] = acc[t] > mx[t] ? acc[t] : mx[t];
        }
        for (int64_t t = 0; t < n; t++) {
            mx[t] = mx[t] == -INFINITY ? 0.0 : mx[t];
            shift += mx[t];
        }
        for (int64_t k = 0; k < K; k++) {
            double *acc = lb + k * CH;
            if (logb) {
                double *lo = logb + t0 * K + k;
                for (int64_t t = 0; t < n; t++) lo[t * K] = acc[t];
            }
            int64_t t = 0;
            for (; t + EL <= n; t += EL) { /* exp_ev: exp_nonpos on four frames (the same results) */
                ev a, mv;
                memcpy(&a, acc + t, sizeof a);
                memcpy(&mv, mx + t, sizeof mv);
                a = exp_ev(a - mv);
                memcpy(acc + t, &a, sizeof a);
            }
            for (; t < n; t++) acc[t] = exp_nonpos(acc[t] - mx[t]);
            double *bo = b + t0 * KP + k;
            for (int64_t t = 0; t < n; t++) bo[t * KP] = acc[t];
        }
        for (int64_t k = K; k < KP; k++)
            for (int64_t t = 0; t < n; t++) b[(t0 + t) * KP + k] = 0.0;
    }
    return shift;
}

/* ------------------------------------------------------------------------------ Python entry points */
/* Per-call scratch of the pair loops: the padded probabilities, alpha-hat / posteriors, exact-fallback lattice,
 * log_b and frame factors of one pair, the emission work, [KP, KP] xi accumulators and the chain's work. */
typedef struct {
    double *mem, *logb, *b, *gamma, *la, *g1, *x1, *ic, *work, *xacc, *xi, *kv;
    v4 *cw;
} pair_scratch_t;

/* The scratch memory of the calling thread, kept between calls (fresh pages for every call cost more than a
 * short sequence's whole recursion). */
static _Thread_local double *tls_mem = NULL;
static _Thread_local size_t tls_len = 0;

static double *thread_scratch(size_t n) {
    if (n > tls_len) {
        free(tls_mem);
        tls_mem = (double *)malloc(sizeof(double) * n);
        tls_len = tls_mem ? n : 0;
    }
    return tls_mem;
}

static int scratch_alloc(pair_scratch_t *s, int64_t T, int64_t K, int64_t D) {
    const int64_t KP = padded_states(K);
    const int64_t n = T * K * 3 + K * K + T * KP * 2 + T + emission_work(D, K) + 2 * KP * KP + 4 * K
                      + 4 * chain_work(KP) + 8;
    s->mem = thread_scratch((size_t)n);
    if (!s->mem) return 0;
    double *q = s->mem;
    s->logb = q; q += T * K;
    s->la = q; q += T * K;
    s->g1 = q; q += T * K;
    s->x1 = q; q += K * K;
    s->b = q; q += T * KP;
    s->gamma = q; q += T * KP;
    s->ic = q; q += T;
    s->work = q; q += emission_work(D, K);
    s->xacc = q; q += KP * KP;
    s->xi = q; q += KP * KP;
    s->kv = q; q += 4 * K;
    s->cw = (v4 *)(((uintptr_t)q + 63) & ~(uintptr_t)63); /* aligned vectors */
    return 1;
}

/* b [L, K] -> the padded [L, KP] layout of the chains. */
static void pad_rows(int64_t L, int64_t K, int64_t KP, const double *b, double *out) {
    for (int64_t t = 0; t < L; t++) {
        for (int64_t j = 0; j < K; j++) out[t * KP + j] = b[t * K + j];
        for (int64_t j = K; j < KP; j++) out[t * KP + j] = 0.0;
    }
}

/* Exact posteriors of a pair into the padded gamma [L, KP] and xi [KP, KP] (scratch s); returns log P. */
static double fb_log_padded(int64_t L, int64_t K, int64_t KP, const chain_t *ch, const double *logb,
                            pair_scratch_t *s) {
    const double ll = fb_log_one(L, L, K, logb, ch->lstart, ch->lA, ch->lend, s->g1, s->x1, s->la, s->kv,
                                 s->kv + K, s->kv + 2 * K);
    pad_rows(L, K, KP, s->g1, s->gamma);
    pad_rows(K, K, KP, s->x1, s->xi);
    for (int64_t i = K; i < KP; i++)
        for (int64_t j = 0; j < KP; j++) s->xi[i * KP + j] = 0.0;
    return ll;
}

/* Scaled posteriors of a pair (padded probabilities b) into s->gamma and s->xi; returns log P relative to the frame
 * shifts and sets *flag = 1 (nothing usable then) when the underflow bound exceeds tol or the pass failed. */
static double fb_pair(int64_t L, const chain_t *ch, const double *b, double tol, pair_scratch_t *s, int *flag) {
    const int64_t KP = ch->KP;
    double c_end, l0, smin;
    int ok;
    double v = forward_one(L, ch, b, s->gamma, s->ic, &l0, &c_end, &smin, &ok, s->cw);
    *flag = 1;
    if (!ok) return v;
    memset(s->xacc, 0, sizeof(double) * (size_t)(KP * KP));
    double bound = backward_one(L, ch, b, c_end, s->ic, s->gamma, s->xacc, s->cw);
    if (!(bound <= tol)) return v;
    for (int64_t i = 0; i < KP * KP; i++) s->xi[i] = s->xacc[i] * ch->A[i];
    *flag = 0;
    return v;
}

/* Scaled log-likelihood of a pair (padded b), vouched for by the first of three underflow bounds that holds
 * (*flag = 1 when none does, or the pass over/underflowed):
 *  1. mixing: when every transition probability is positive, the backward variables of any two states differ by
 *     at most the factor rho (max over columns of A of max / min entry), and since sum_j alpha_t(j) beta_t(j) = 1
 *     with sum_j alpha_t(j) = s_t, max_i beta_t(i) <= rho / s_t: the backward bound is at most
 *     (K + 1) K u_min (rho L / min_t s_t + ic_{L-1} / c_end), known after the forward pass alone;
 *  2. decay: a lost value gains at most a factor 1 per frame (decay after the first frame <= limit);
 *  3. the backward bound itself (one more pass). */
static double forward_pair(int64_t L, const chain_t *ch, const double *b, double tol, pair_scratch_t *s, int *flag,
                           double limit) {
    double c_end, l0, smin;
    int ok;
    double v = forward_one(L, ch, b, NULL, s->ic, &l0, &c_end, &smin, &ok, s->cw);
    *flag = 1;
    if (!ok) return v;
    const double kk = underflow_unit(ch->K);
    if (kk * (ch->rho * (double)L / smin + s->ic[L - 1] / c_end) <= tol) { *flag = 0; return v; }
    if (l0 - v <= limit) { *flag = 0; return v; }
    double bound = backward_one(L, ch, b, c_end, s->ic, NULL, NULL, s->cw);
    *flag = !(bound <= tol);
    return v;
}

static PyObject *py_forward(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, pll, pflag, M;
    double limit, tol;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKKKddK", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend, &pll,
                          &pflag, &limit, &tol, &M))
        return NULL;
    const double *b = (const double *)pb;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *ll = (double *)pll;
    int64_t *flag = (int64_t *)pflag;
    chains_t cs;
    pair_scratch_t s;
    if (!chains_build(&cs, (int64_t)M, K, (const double *)pstart, (const double *)ptrans, (const double *)pend, 0))
        return PyErr_NoMemory();
    if (!scratch_alloc(&s, T, K, 1)) { chains_free(&cs); return PyErr_NoMemory(); }
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const chain_t *ch = cs.c + model[p];
        const int64_t L = len[p];
        int fl;
        pad_rows(L, K, ch->KP, b + p * T * K, s.b);
        ll[p] = forward_pair(L, ch, s.b, tol, &s, &fl, limit);
        flag[p] = fl;
    }
    Py_END_ALLOW_THREADS
    chains_free(&cs);
    Py_RETURN_NONE;
}

static PyObject *py_forward_backward(PyObject *self, PyObject *args) {
    long long P, T, K;
    unsigned long long pb, plen, pstart, ptrans, pmodel, pend, pgamma, pxi, pll, pflag, M;
    double tol;
    if (!PyArg_ParseTuple(args, "LLLKKKKKKKKKKdK", &P, &T, &K, &pb, &plen, &pstart, &ptrans, &pmodel, &pend,
                          &pgamma, &pxi, &pll, &pflag, &tol, &M))
        return NULL;
    const double *b = (const double *)pb;
    const int64_t *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *gamma = (double *)pgamma, *xi = (double *)pxi, *ll = (double *)pll;
    int64_t *flag = (int64_t *)pflag;
    chains_t cs;
    pair_scratch_t s;
    if (!chains_build(&cs, (int64_t)M, K, (const double *)pstart, (const double *)ptrans, (const double *)pend, 0))
        return PyErr_NoMemory();
    if (!scratch_alloc(&s, T, K, 1)) { chains_free(&cs); return PyErr_NoMemory(); }
    Py_BEGIN_ALLOW_THREADS
    for (int64_t p = 0; p < P; p++) {
        const chain_t *ch = cs.c + model[p];
        const int64_t L = len[p], KP = ch->KP;
        double *g = gamma + p * T * K, *xp = xi + p * K * K;
        double c_end, l0, smin;
        int ok;
        memset(g, 0, sizeof(double) * (size_t)(T * K));
        memset(xp, 0, sizeof(double) * (size_t)(K * K));
        pad_rows(L, K, KP, b + p * T * K, s.b);
        double v = forward_one(L, ch, s.b, s.gamma, s.ic, &l0, &c_end, &smin, &ok, s.cw);
        ll[p] = v;
        if (!ok) { flag[p] = 1; continue; }
        memset(s.xacc, 0, sizeof(double) * (size_t)(KP * KP));
        double bound = backward_one(L, ch, s.b, c_end, s.ic, s.gamma, s.xacc, s.cw);
        for (int64_t t = 0; t < L; t++)
            for (int64_t j = 0; j < K; j++) g[t * K + j] = s.gamma[t * KP + j];
        for (int64_t i = 0; i < K; i++)
            for (int64_t j = 0; j < K; j++) xp[i * K + j] = s.xacc[i * KP + j] * ch->A[i * KP + j];
        flag[p] = !(bound <= tol);
    }
    Py_END_ALLOW_THREADS
    chains_free(&cs);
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
        const int64_t m = model[p];
        ll[p] = fb_log_one(len[p], T, K, lb + p * T * K, ls + m * K, lt + m * K * K, le ? le + m * K : NULL,
                           gamma + p * T * K, xi + p * K * K, la, lbeta, nb, v);
    }
    Py_END_ALLOW_THREADS
    free(la);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------------- fused Gaussian scoring */
/* What both fused kernels build: the chains (from logs), the Gaussian states and the pair scratch. 0 when out of
 * memory (nothing left allocated). */
typedef struct {
    chains_t cs;
    gauss_t gs;
    pair_scratch_t s;
} fused_t;

static int fused_setup(fused_t *f, int64_t M, int64_t T, int64_t D, int64_t K, unsigned long long pls,
                       unsigned long long plt, unsigned long long ple, unsigned long long pmean,
                       unsigned long long pcov, int full) {
    if (!chains_build(&f->cs, M, K, (const double *)pls, (const double *)plt, (const double *)ple, 1)) return 0;
    if (!gauss_build(&f->gs, M, K, D, (const double *)pmean, (const double *)pcov, full)) {
        chains_free(&f->cs);
        return 0;
    }
    if (!scratch_alloc(&f->s, T, K, D)) { chains_free(&f->cs); free(f->gs.buf); return 0; }
    return 1;
}

static void fused_free(fused_t *f) {
    free(f->gs.buf);
    chains_free(&f->cs);
}

/* Exact log P(x | model m) of one sequence x [L, D]: emissions, the scaled forward pass with its bounds, the exact
 * log-space recursion when they do not vouch for it. */
static double score_pair(int64_t L, const double *x, int64_t m, const chains_t *cs, const gauss_t *gs,
                         pair_scratch_t *s, double tol) {
    const chain_t *ch = cs->c + m;
    double shift = gauss_emissions(L, x, NULL, gs, m, NULL, s->b, ch->KP, s->work);
    int flag;
    double v = forward_pair(L, ch, s->b, tol, s, &flag, loss_limit(L, cs->K));
    if (!flag) return v + shift;
    gauss_emissions(L, x, NULL, gs, m, s->logb, s->b, ch->KP, s->work); /* the exact recursion, on log densities */
    return forward_log_one(L, cs->K, s->logb, ch->lstart, ch->lA, ch->lend, s->la);
}

/* gauss_score(P, T, D, K, M, X [N, T, D], seq [P] or 0, len [N], model [P] or 0, log_start [M, K],
 *             log_trans [M, K, K], log_end [M, K] or 0, means [M, K, D], cov (variances [M, K, D] or Cholesky
 *             [M, K, D, D]), full, out ll [P], tol) -> True, or False when a frame is not finite
 * Exact log P(x_seq[p] | model[p]) of P pairs (seq = model = 0: the P = N sequences under model 0): emissions,
 * the scaled forward pass with its two underflow bounds, the exact log-space recursion for the pairs they do not
 * vouch for (nothing is computed past a non-finite frame). */
static PyObject *py_gauss_score(PyObject *self, PyObject *args) {
    long long P, T, D, K, M;
    unsigned long long px, pseq, plen, pmodel, pls, plt, ple, pmean, pcov, pll;
    int full;
    double tol;
    if (!PyArg_ParseTuple(args, "LLLLLKKKKKKKKKiKd", &P, &T, &D, &K, &M, &px, &pseq, &plen, &pmodel, &pls, &plt,
                          &ple, &pmean, &pcov, &full, &pll, &tol))
        return NULL;
    const double *X = (const double *)px;
    const int64_t *seq = (const int64_t *)pseq, *len = (const int64_t *)plen, *model = (const int64_t *)pmodel;
    double *ll = (double *)pll;
    int bad = 0;
    fused_t f;
    if (!fused_setup(&f, M, T, D, K, pls, plt, ple, pmean, pcov, full)) return PyErr_NoMemory();
    chains_t cs = f.cs;
    gauss_t gs = f.gs;
    pair_scratch_t s = f.s;
    Py_BEGIN_ALLOW_THREADS
    int64_t checked = -1;
    for (int64_t p = 0; p < P && !bad; p++) {
        const int64_t n = seq ? seq[p] : p, m = model ? model[p] : 0, L = len[n];
        const double *x = X + n * T * D;
        if (n != checked) {
            if (!all_finite(x, L * D)) { bad = 1; break; }
            checked = n;
        }
        ll[p] = score_pair(L, x, m, &cs, &gs, &s, tol);
    }
    Py_END_ALLOW_THREADS
    fused_free(&f);
    return PyBool_FromLong(!bad);
}

/* 2^y for y <= 0 on four lanes (the bank's four-lane scoring, whose log densities are in log2 units): y = n + r with
 * n = round(y), |r| <= 1/2 exact (no Cody-Waite constants), p(r) = sum_i c_i ln2^i r^i (exp_nonpos's coefficients
 * times ln 2^i, rounded to double) by Estrin's scheme (the K exponentials of a frame are latency-bound in Horner's
 * 11-step chain on four-lane cores), and 2^n added to p's exponent bits (exact: every result that is not flushed
 * is a normal number, p(r) >= 1 where n = -1022). n's bits are kd's shifted by 52: the shifter's own bits
 * (1.5 2^52) leave the 64-bit word in the shift, so no subtraction is needed. Below -1022 (log2 DBL_MIN) the result
 * is flushed to zero by a mask, as in exp_nonpos; NaN stays NaN. On 1.7e7 random arguments in [-1022, 0] and
 * [-2, 0] it is within 1.72 ulp of exp2l (95.6 % within 1 ulp); 13 floating-point operations on the FMA pipes
 * instead of 15. */
static inline __attribute__((always_inline)) ev exp2_ev(ev y) {
    const double shifter = 6755399441055744.0;
    const evi small = y < -1022.0;
    const ev kd = y + shifter;
    const ev n = kd - shifter;
    const ev r = y - n;
    const ev r2 = r * r, r4 = r2 * r2;
    const ev p01 = r * 0.6931471805599453 + 1.0, p23 = r * 0.055504108664821625 + 0.2402265069591016,
             p45 = r * 0.0013333558146406451 + 0.009618129107587223,
             p67 = r * 1.5252733841579287e-05 + 0.00015403530463766596,
             p89 = r * 1.017805707615539e-07 + 1.3215432514189648e-06,
             pab = r * 4.4558199665721414e-10 + 7.0741981587913455e-09;
    const ev q0 = p23 * r2 + p01, q1 = p67 * r2 + p45, q2 = pab * r2 + p89;
    const ev p = (q2 * r4 + q1) * r4 + q0;
    return (ev)(~small & ((evi)p + ((evi)kd << 52)));
}

/* ------------------------------------------------------------------- fused Gaussian scoring, 8 or 4 lanes */
/* gauss_score_lanes(N, T, D, K, M, X [N, T, D], len [N], order [N] (the sequences by decreasing length), log_start,
 *                   log_trans, log_end or 0, means, cov, full, out ll [M, N], tol) -> True, or False when a frame
 *                   is not finite
 * Every sequence under every model (the bank's cross product): sequences sorted by length are interleaved W to a
 * vector once (W = 8 or 4, see lanes_wide), then each model runs its recursion on W sequences at a time (emissions in the difference
 * form, exp(log b_k - g_max) <= 1 with g_max the model's largest log normaliser, the chain's non-zero entries
 * only, rescaling by exact powers of two when a lane's mass falls below 2^-64). Each pair is vouched for by the
 * mixing or the decay bound of forward_pair; the pairs neither vouches for are recomputed by score_pair. */
typedef double v8 __attribute__((vector_size(64)));
typedef long long v8i __attribute__((vector_size(64)));
#define LANES 8 /* the most lanes per vector */
#define LANES_MAX_K 32

static inline v8 vsel(v8i mask, v8 a, v8 b) { return (v8)((mask & (v8i)a) | (~mask & (v8i)b)); }

/* exp(x) for x <= 0 on eight lanes at once (NaN stays NaN, below EXP_FLUSH_BELOW flushed to zero as in exp_nonpos),
 * by a 16-entry table: x = (16 q + j) ln 2 / 16 + r with |r| <= ln 2 / 32 (Cody-Waite, the high part of ln 2 / 16
 * with 20 trailing zero bits, so n ln2_hi is exact), exp(x) = 2^q 2^(j/16) p(r). The table 2^(j/16) (rounded to
 * double) is held in two vectors and read by one two-vector permutation; p is the degree-6 Chebyshev fit of exp on
 * [-1.001 ln 2 / 32, 1.001 ln 2 / 32] (mpmath.chebyfit at 60 digits, approximation error 7e-18), and
 * 2^(j/16) p(r) = t + t (p(r) - 1) is one fused rounding. On 3.2e7 random arguments in [-708.4, 0] it is within
 * 1 ulp of libm's exp, like exp_nonpos, in 17 vector operations instead of 23; the two may differ in the last bit. */
#define EXPT_INV 23.083120654223414           /* 16 / ln 2 */
#define EXPT_HI 0.043321698780346196          /* ln 2 / 16, high part */
#define EXPT_LO 4.650385693757748e-12         /* ln 2 / 16 - EXPT_HI */
static const v8 EXPT_TAB_LO = {1.0, 1.0442737824274138, 1.0905077326652577, 1.1387886347566916, 1.189207115002721,
                               1.241857812073484, 1.2968395546510096, 1.3542555469368927};
static const v8 EXPT_TAB_HI = {1.4142135623730951, 1.4768261459394993, 1.5422108254079407, 1.6104903319492543,
                               1.681792830507429, 1.7562521603732995, 1.8340080864093424, 1.9152065613971474};
#define EXPT_POLY1(r) /* p(r) - 1 */ \
    ((((((r) * 0.001388909294024313 + 0.008333496574683201) * (r) + 0.04166666666187011) * (r) + \
       0.16666666662829413) * (r) + 0.5000000000000003) * (r) + 1.0000000000000022) * (r)

static inline __attribute__((always_inline)) v8 exp_v8(v8 x) {
    const double shifter = 6755399441055744.0;
    int64_t sbits;
    memcpy(&sbits, &shifter, sizeof sbits);
    const v8i small = x < EXP_FLUSH_BELOW;
    x = vsel(small, (v8){0}, x);
    const v8 kd = x * EXPT_INV + shifter;
    const v8 n = kd - shifter;
    const v8 r = (x - n * EXPT_HI) - n * EXPT_LO;
    const v8i ni = (v8i)kd - sbits;                 /* 16 q + j, in [-16352, 0] */
    const v8 t = __builtin_shuffle(EXPT_TAB_LO, EXPT_TAB_HI, ni & 15);
    const v8 sc = (v8)(((ni >> 4) + 1023) << 52);   /* 2^q, q in [-1022, 0] */
    return vsel(small, (v8){0}, (t * EXPT_POLY1(r) + t) * sc); /* t p(r) = t + t (p(r) - 1), one rounding */
}

typedef struct {
    double g[LANES_MAX_K], gmax, start[LANES_MAX_K], fin[LANES_MAX_K], rho;
    const double *sq, *nms; /* diagonal models: sq [D, K] = sqrt(unit / (2 var)) and nms [D, K] = -mu sq */
} lane_model_t;

/* The lane form of model m; unit: that of the log densities (see DEFINE_LANES_IMPL); sq: scratch of 2 K D doubles
 * (diagonal models). */
static void lane_model(const chain_t *ch, const gauss_t *gs, int64_t m, double unit, double *sq, lane_model_t *lm) {
    const int64_t K = ch->K, D = gs->D;
    if (!gs->full) {
        const double *mean = gs->mean + m * K * D, *hp = gs->hp + m * K * D;
        double *nms = sq + K * D;
        for (int64_t k = 0; k < K; k++)
            for (int64_t d = 0; d < D; d++) {
                sq[d * K + k] = sqrt(hp[k * D + d] * unit);
                nms[d * K + k] = -(mean[k * D + d] * sq[d * K + k]);
            }
        lm->sq = sq;
        lm->nms = nms;
    }
    lm->gmax = -INFINITY;
    for (int64_t k = 0; k < K; k++) lm->gmax = gs->g[m * K + k] > lm->gmax ? gs->g[m * K + k] : lm->gmax;
    for (int64_t k = 0; k < K; k++) {
        lm->g[k] = gs->g[m * K + k] - lm->gmax;
        lm->start[k] = ch->start[k];
        lm->fin[k] = ch->fin[k];
    }
    lm->rho = ch->rho;
}

/* One model on one block of LW sequences xb [Tb, D, LW] with lengths Lb[LW] (descending) and their decay limits
 * lim[LW] (loss_limit). Writes the complete log-likelihoods ll[LW] and flag[LW] (1: neither bound vouches for the
 * pair; the decay bound is only tried where the mixing bound fails). K is a constant in the fixed-size
 * instances (all loops over states unrolled); BAND2 = 1: every transition goes from state j - 1 or j to j (a
 * left-right chain with jumps of one state), so the transition step costs 2 K products instead of K^2.
 * LUNIT: the unit of the log densities handed to LEXP (1: natural logs and exp; log2 e: log2 units and exp2_ev, the
 * factor folded into the precomputed sq, g and the full form's 1/2). BC = 1: the per-state constants (sq, mu sq, the
 * transition entries) are held as vectors, read as memory operands (AVX2 has no broadcast operands; the fixed-K
 * four-lane instances). */
#define DEFINE_LANES_IMPL(SFX, LV, LVI, LW, LEXP, LSEL, LUNIT)                                                        \
static inline __attribute__((always_inline)) void lanes_impl_##SFX(                                                    \
    int64_t Tb, int64_t D, const int64_t K, const int BAND2, const int BC, const double *xb, const int64_t *Lb,        \
    const double *lim, const chain_t *ch, const lane_model_t *lm, const gauss_t *gs, int64_t m, double tol,            \
    double *ll, int *flag) {                                                                                           \
    const int64_t KP = ch->KP;                                                                                         \
    const double *A = ch->A, *mean = gs->mean + m * K * D, *hp = gs->hp + m * K * D;                                   \
    const double *chol = gs->full ? gs->chol + m * K * D * D : NULL;                                                   \
    const double kk = underflow_unit(K);                                                                               \
    LV al[LANES_MAX_K], bk[LANES_MAX_K], nw[LANES_MAX_K], z[16];                                                       \
    LV smin = {0}, s0 = {0}, last_scale = {0};                                                                         \
    LVI E = {0};                                                                                                       \
    int64_t next = 0; /* the last `next` lanes have ended */                                                           \
    /* diagonal densities as g_k - sum_d (x_d sq_dk - mu_kd sq_dk)^2 with sq = sqrt(0.5 / var) (lane_model): a         \
     * product-sum and a product-difference per dimension, dimensions outermost (the states are independent chains) */ \
    const double *sq = lm->sq, *nms = lm->nms;                                                                         \
    double gu[LANES_MAX_K];                                                                                            \
    LV sqv[LANES_MAX_K * 16], nmv[LANES_MAX_K * 16], Av[LANES_MAX_K * LANES_MAX_K]; /* BC = 1 only */                 \
    const double *gk = (LUNIT) == 1.0 ? lm->g : gu;                                                                    \
    if ((LUNIT) != 1.0)                                                                                                \
        for (int64_t k = 0; k < K; k++) gu[k] = lm->g[k] * (LUNIT);                                                    \
    if (!chol && BC)                                                                                                   \
        for (int64_t i = 0; i < K * D; i++) { sqv[i] = (LV){0} + sq[i]; nmv[i] = (LV){0} + nms[i]; }                   \
    if (BC)                                                                                                            \
        for (int64_t i = 0; i < K; i++)                                                                                \
            for (int64_t j = 0; j < K; j++) Av[i * K + j] = (LV){0} + A[i * KP + j];                                   \
    for (int64_t t = 0; t < Tb; t++) {                                                                                 \
        const double *xt = xb + t * D * LW;                                                                            \
        if (!chol) {                                                                                                   \
            _Pragma("GCC unroll 16")                                                                                   \
            for (int64_t k = 0; k < K; k++) bk[k] = (LV){0} + gk[k];                                                   \
            for (int64_t d = 0; d < D; d++) {                                                                          \
                LV xd;                                                                                                 \
                memcpy(&xd, xt + d * LW, sizeof xd);                                                                   \
                const double *sqd = sq + d * K, *nmd = nms + d * K;                                                    \
                const LV *sqdv = sqv + (BC ? d * K : 0), *nmdv = nmv + (BC ? d * K : 0);                               \
                _Pragma("GCC unroll 16")                                                                               \
                for (int64_t k = 0; k < K; k++) {                                                                      \
                    const LV e = BC ? xd * sqdv[k] + nmdv[k] : xd * sqd[k] + nmd[k];                                   \
                    bk[k] -= e * e;                                                                                    \
                }                                                                                                      \
            }                                                                                                          \
        } else {                                                                                                       \
            for (int64_t k = 0; k < K; k++) {                                                                          \
                const double *mu = mean + k * D, *h = hp + k * D, *Lk = chol + k * D * D;                              \
                LV acc = {0};                                                                                          \
                for (int64_t i = 0; i < D; i++) {                                                                      \
                    LV zi;                                                                                             \
                    memcpy(&zi, xt + i * LW, sizeof zi);                                                               \
                    zi -= mu[i];                                                                                       \
                    for (int64_t j = 0; j < i; j++) zi -= Lk[i * D + j] * z[j];                                        \
                    zi *= h[i];                                                                                        \
                    z[i] = zi;                                                                                         \
                    acc += zi * zi;                                                                                    \
                }                                                                                                      \
                bk[k] = gk[k] - (0.5 * (LUNIT)) * acc;                                                                 \
            }                                                                                                          \
        }                                                                                                              \
        _Pragma("GCC unroll 16")                                                                                       \
        for (int64_t k = 0; k < K; k++) bk[k] = LEXP(bk[k]); /* unrolled: K independent chains */                      \
        LV s = {0};                                                                                                    \
        if (t == 0) {                                                                                                  \
            for (int64_t k = 0; k < K; k++) { al[k] = lm->start[k] * bk[k]; s += al[k]; }                              \
            s0 = s;                                                                                                    \
            smin = s;                                                                                                  \
        } else {                                                                                                       \
            if (BAND2) {                                                                                               \
                _Pragma("GCC unroll 16")                                                                               \
                for (int64_t j = 0; j < K; j++)                                                                        \
                    nw[j] = BC ? (j ? Av[(j - 1) * K + j] * al[j - 1] + Av[j * K + j] * al[j] : Av[0] * al[0])         \
                               : (j ? A[(j - 1) * KP + j] * al[j - 1] + A[j * KP + j] * al[j] : A[0] * al[0]);         \
            } else {                                                                                                   \
                for (int64_t j = 0; j < K; j++) nw[j] = (LV){0};                                                       \
                _Pragma("GCC unroll 16")                                                                               \
                for (int64_t i = 0; i < K; i++) {                                                                      \
                    const LV a = al[i];                                                                                \
                    const double *row = A + i * KP;                                                                    \
                    const LV *rowv = Av + (BC ? i * K : 0);                                                            \
                    _Pragma("GCC unroll 16")                                                                           \
                    for (int64_t j = 0; j < K; j++) nw[j] += BC ? rowv[j] * a : row[j] * a;                            \
                }                                                                                                      \
            }                                                                                                          \
            LV part[LANES_MAX_K] = {0}; /* the new mass summed by pairs (a tree, not a chain of K additions) */         \
            _Pragma("GCC unroll 16")                                                                                   \
            for (int64_t j = 0; j < K; j++) { al[j] = nw[j] * bk[j]; part[j] = al[j]; }                               \
            _Pragma("GCC unroll 6")                                                                                    \
            for (int64_t w = 1; w < K; w *= 2) {                                                                       \
                _Pragma("GCC unroll 16")                                                                               \
                for (int64_t i = 0; i + w < K; i += 2 * w) part[i] += part[i + w];                                     \
            }                                                                                                          \
            s = part[0];                                                                                               \
            smin = LSEL(s < smin, s, smin);                                                                            \
        }                                                                                                              \
        /* rescale lanes whose mass fell below 2^-64 (always at frame 0) into [1/2, 1) by an exact power of two */     \
        LVI lo = (s < RESCALE_BELOW) | (t == 0 ? ~(LVI){0} : (LVI){0});                                                \
        int any_lo; /* most frames rescale no lane: the exponents, scales and K products are skipped */                \
        ANY_LANE(any_lo, lo, LVI, LW);                                                                                 \
        if (any_lo) {                                                                                                  \
            const LVI ex = lo & ((((LVI)s >> 52) & 0x7ff) - 1022);                                                     \
            const LV scale = (LV)((1023 - ex) << 52);                                                                  \
            for (int64_t k = 0; k < K; k++) al[k] *= scale;                                                            \
            E += ex;                                                                                                   \
            last_scale = scale;                                                                                        \
        } else {                                                                                                       \
            last_scale = (LV){0} + 1.0;                                                                                \
        }                                                                                                              \
        while (next < LW && Lb[LW - 1 - next] - 1 == t) { /* lanes ending here (the shortest last) */                  \
            const int l = (int)(LW - 1 - next);                                                                        \
            double c_end = 0.0;                                                                                        \
            for (int64_t k = 0; k < K; k++) c_end += al[k][l] * lm->fin[k];                                            \
            const double lr = (double)E[l] * 0.6931471805599453 + log(c_end);                                          \
            const double L = (double)Lb[l];                                                                            \
            const int ok = smin[l] >= DBL_MIN && c_end > 0.0 && isfinite(lr); /* no frame's mass underflowed */        \
            const int mixing = kk * (lm->rho * L / smin[l] + last_scale[l] / c_end) <= tol;                            \
            ll[l] = lr + L * lm->gmax;                                                                                 \
            flag[l] = !(ok && (mixing || log(s0[l]) - lr <= lim[l])); /* mixing, or else decay */                      \
            next++;                                                                                                    \
        }                                                                                                              \
        if (next == LW) break;                                                                                         \
    }                                                                                                                  \
}

/* The instances of one width SFX (vector types LV, LVI, LW lanes) compiled for TARGET: fixed K up to 16, dense or
 * banded, and any K. */
#define DEFINE_LANES_K(SFX, TARGET, BC, K_)                                                                         \
    TARGET static void lanes_##SFX##_d##K_(int64_t Tb, int64_t D, const double *xb, const int64_t *Lb,            \
                                           const double *lim, const chain_t *ch, const lane_model_t *lm,          \
                                           const gauss_t *gs, int64_t m, double tol, double *ll, int *flag) {     \
        lanes_impl_##SFX(Tb, D, K_, 0, BC, xb, Lb, lim, ch, lm, gs, m, tol, ll, flag);                            \
    }                                                                                                             \
    TARGET static void lanes_##SFX##_b##K_(int64_t Tb, int64_t D, const double *xb, const int64_t *Lb,            \
                                           const double *lim, const chain_t *ch, const lane_model_t *lm,          \
                                           const gauss_t *gs, int64_t m, double tol, double *ll, int *flag) {     \
        lanes_impl_##SFX(Tb, D, K_, 1, BC, xb, Lb, lim, ch, lm, gs, m, tol, ll, flag);                            \
    }
#define LANES_CASE(SFX, K_)                                                                                       \
    case 2 * K_: lanes_##SFX##_d##K_(Tb, D, xb, Lb, lim, ch, lm, gs, m, tol, ll, flag); break;                   \
    case 2 * K_ + 1: lanes_##SFX##_b##K_(Tb, D, xb, Lb, lim, ch, lm, gs, m, tol, ll, flag); break;
#define DEFINE_LANES(SFX, TARGET, LV, LVI, LW, LEXP, LSEL, LUNIT, BC)                                                   \
    DEFINE_LANES_IMPL(SFX, LV, LVI, LW, LEXP, LSEL, LUNIT)                                                        \
    DEFINE_LANES_K(SFX, TARGET, BC, 1) DEFINE_LANES_K(SFX, TARGET, BC, 2) DEFINE_LANES_K(SFX, TARGET, BC, 3)                  \
    DEFINE_LANES_K(SFX, TARGET, BC, 4) DEFINE_LANES_K(SFX, TARGET, BC, 5) DEFINE_LANES_K(SFX, TARGET, BC, 6)                  \
    DEFINE_LANES_K(SFX, TARGET, BC, 7) DEFINE_LANES_K(SFX, TARGET, BC, 8) DEFINE_LANES_K(SFX, TARGET, BC, 9)                  \
    DEFINE_LANES_K(SFX, TARGET, BC, 10) DEFINE_LANES_K(SFX, TARGET, BC, 11) DEFINE_LANES_K(SFX, TARGET, BC, 12)               \
    DEFINE_LANES_K(SFX, TARGET, BC, 13) DEFINE_LANES_K(SFX, TARGET, BC, 14) DEFINE_LANES_K(SFX, TARGET, BC, 15)               \
    DEFINE_LANES_K(SFX, TARGET, BC, 16)                                                                               \
    TARGET static void lanes_##SFX##_dn(int64_t Tb, int64_t D, const double *xb, const int64_t *Lb,               \
                                        const double *lim, const chain_t *ch, const lane_model_t *lm,             \
                                        const gauss_t *gs, int64_t m, double tol, double *ll, int *flag) {        \
        lanes_impl_##SFX(Tb, D, ch->K, 0, 0, xb, Lb, lim, ch, lm, gs, m, tol, ll, flag);                          \
    }                                                                                                             \
    static void lanes_##SFX##_block(int64_t Tb, int64_t D, const double *xb, const int64_t *Lb, const double *lim,\
                                    const chain_t *ch, const lane_model_t *lm, const gauss_t *gs, int64_t m,      \
                                    double tol, double *ll, int *flag, int banded) {                              \
        switch (ch->K * 2 + (banded != 0)) {                                                                      \
        LANES_CASE(SFX, 1) LANES_CASE(SFX, 2) LANES_CASE(SFX, 3) LANES_CASE(SFX, 4) LANES_CASE(SFX, 5)             \
        LANES_CASE(SFX, 6) LANES_CASE(SFX, 7) LANES_CASE(SFX, 8) LANES_CASE(SFX, 9) LANES_CASE(SFX, 10)            \
        LANES_CASE(SFX, 11) LANES_CASE(SFX, 12) LANES_CASE(SFX, 13) LANES_CASE(SFX, 14) LANES_CASE(SFX, 15)        \
        LANES_CASE(SFX, 16)                                                                                       \
        default: lanes_##SFX##_dn(Tb, D, xb, Lb, lim, ch, lm, gs, m, tol, ll, flag);                              \
        }                                                                                                         \
    }

/* Eight lanes (exp_v8, natural units) where the CPU has AVX-512 (x86-64-v4), compiled for it alone; four lanes of
 * AVX2's native width (log2 units, exp2_ev, constants as vectors) on the other x86 CPUs, where the eight-lane code is
 * split into 256-bit halves and its table permutation, comparisons and shifts into scalar code (measured 10x slower
 * on an AVX2-only EPYC). The widths differ in the last bits (exp_v8 within 1 ulp of libm's exp, exp2_ev within
 * 1.72 ulp of exp2l; the log2 units round the densities differently). Other architectures: eight lanes. */
#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__) && __GNUC__ >= 11
#define LANES_WIDE_TARGET __attribute__((target("arch=x86-64-v4")))
#define LANES_NARROW_TARGET __attribute__((target_clones("arch=x86-64-v3", "default")))
static int lanes_wide(void) {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
           __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512vl") &&
           __builtin_cpu_supports("avx512cd");
}
#elif defined(__x86_64__)
#define LANES_WIDE_TARGET MULTIVERSION
#define LANES_NARROW_TARGET MULTIVERSION
static int lanes_wide(void) { return 0; }
#else
#define LANES_WIDE_TARGET MULTIVERSION
#define LANES_NARROW_TARGET MULTIVERSION
static int lanes_wide(void) { return 1; }
#endif
DEFINE_LANES(w8, LANES_WIDE_TARGET, v8, v8i, 8, exp_v8, vsel, 1.0, 0)
DEFINE_LANES(w4, LANES_NARROW_TARGET, ev, evi, EL, exp2_ev, esel, LOG2E, 1)

/* Whether every transition of the chain goes from state j - 1 or j to j. */
static int band2(const chain_t *ch) {
    for (int64_t i = 0; i < ch->K; i++)
        for (int64_t j = 0; j < ch->K; j++)
            if (ch->A[i * ch->KP + j] != 0.0 && (j < i || j > i + 1)) return 0;
    return 1;
}

static PyObject *py_gauss_score_lanes(PyObject *self, PyObject *args) {
    long long N, T, D, K, M;
    unsigned long long px, plen, porder, pls, plt, ple, pmean, pcov, pll;
    int full;
    double tol;
    if (!PyArg_ParseTuple(args, "LLLLLKKKKKKKKiKd", &N, &T, &D, &K, &M, &px, &plen, &porder, &pls, &plt, &ple, &pmean,
                          &pcov, &full, &pll, &tol))
        return NULL;
    if (K > LANES_MAX_K || D > 16) { PyErr_SetString(PyExc_ValueError, "gauss_score_lanes: K <= 32, D <= 16"); return NULL; }
    const double *X = (const double *)px;
    const int64_t *len = (const int64_t *)plen;
    double *ll = (double *)pll;
    fused_t f;
    if (!fused_setup(&f, M, T, D, K, pls, plt, ple, pmean, pcov, full)) return PyErr_NoMemory();
    const int W = lanes_wide() ? 8 : EL; /* lanes per vector */
    const int64_t NB = (N + W - 1) / W;
    int64_t *order = (int64_t *)malloc(sizeof(int64_t) * (size_t)(NB * W));
    double *xb = (double *)malloc(sizeof(double) * (size_t)(NB * T * D * W));
    lane_model_t *lms = (lane_model_t *)malloc(sizeof(lane_model_t) * (size_t)M);
    double *sqs = (double *)malloc(sizeof(double) * (size_t)(2 * M * K * D + 1));
    int *flags = (int *)malloc(sizeof(int) * (size_t)(M * N)), *banded = (int *)malloc(sizeof(int) * (size_t)(M + 1));
    if (!order || !xb || !lms || !sqs || !flags || !banded) {
        free(order); free(xb); free(lms); free(sqs); free(flags); free(banded); fused_free(&f);
        return PyErr_NoMemory();
    }
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    for (int64_t n = 0; n < N && !bad; n++) bad = !all_finite(X + n * T * D, len[n] * D);
    if (!bad) {
        memcpy(order, (const int64_t *)porder, sizeof(int64_t) * (size_t)N);
        for (int64_t i = N; i < NB * W; i++) order[i] = order[N - 1]; /* idle lanes repeat the last sequence */
        for (int64_t blk = 0; blk < NB; blk++) {
            double *o = xb + blk * T * D * W;
            for (int l = 0; l < W; l++) {
                const int64_t n = order[blk * W + l], L = len[n];
                const double *x = X + n * T * D;
                for (int64_t t = 0; t < T; t++)
                    for (int64_t d = 0; d < D; d++) o[(t * D + d) * W + l] = t < L ? x[t * D + d] : 0.0;
            }
        }
        for (int64_t m = 0; m < M; m++) {
            lane_model(f.cs.c + m, &f.gs, m, W == 8 ? 1.0 : LOG2E, sqs + 2 * m * K * D, lms + m);
            banded[m] = band2(f.cs.c + m);
        }
        /* blocks outermost: a block's frames stay in the L1 cache while every model scores them */
        for (int64_t blk = 0; blk < NB; blk++) {
            int64_t Lb[LANES];
            double lim[LANES];
            for (int l = 0; l < W; l++) {
                Lb[l] = len[order[blk * W + l]];
                lim[l] = loss_limit(Lb[l], K);
            }
            for (int64_t m = 0; m < M; m++) {
                double lb[LANES];
                int fl[LANES];
                (W == 8 ? lanes_w8_block : lanes_w4_block)(Lb[0], D, xb + blk * T * D * W, Lb, lim, f.cs.c + m,
                                                           lms + m, &f.gs, m, tol, lb, fl, banded[m]);
                for (int l = 0; l < W && blk * W + l < N; l++) {
                    const int64_t n = order[blk * W + l];
                    ll[m * N + n] = lb[l];
                    flags[m * N + n] = fl[l];
                }
            }
        }
        for (int64_t m = 0; m < M; m++)
            for (int64_t n = 0; n < N; n++)
                if (flags[m * N + n]) ll[m * N + n] = score_pair(len[n], X + n * T * D, m, &f.cs, &f.gs, &f.s, tol);
    }
    Py_END_ALLOW_THREADS
    free(order); free(xb); free(lms); free(sqs); free(flags); free(banded);
    fused_free(&f);
    return PyBool_FromLong(!bad);
}

/* ------------------------------------------------------------------------- moments of the E-step */
/* The frame features of one sequence x [L, D] about c [D] (or the origin): x_t - c, then (x_t - c)_d^2 (full = 0) or
 * the products (x_t - c)_i (x_t - c)_j, i <= j (full = 1) -> feat [L, F]. */
static void frame_features(int64_t L, int64_t D, int64_t F, int full, const double *x, const double *c, double *feat) {
    for (int64_t t = 0; t < L; t++) {
        const double *xt = x + t * D;
        double *ft = feat + t * F;
        for (int64_t d = 0; d < D; d++) ft[d] = xt[d] - (c ? c[d] : 0.0);
        if (full) {
            int64_t f = D;
            for (int64_t i = 0; i < D; i++)
                for (int64_t j = i; j < D; j++) ft[f++] = ft[i] * ft[j];
        } else {
            for (int64_t d = 0; d < D; d++) ft[D + d] = ft[d] * ft[d];
        }
    }
}

/* Adds one weighted sequence's moments to its model's sums: post[k] += w gamma_t(k), mom[k, f] += w gamma_t(k)
 * feat_t(f) (gamma [L, KP], feat [L, F]). State by state, each sum receives the same additions in the same (frame)
 * order as a loop over frames would give it, and fp-contract is off so that product and sum round separately in
 * every instance: the sums are the same to the bit. F is a constant in the fixed-size instances (the sums of a
 * state stay in registers). */
#define MOMENTS_MAX_F 16
static inline __attribute__((always_inline)) void moments_impl(int64_t L, int64_t K, int64_t KP, const int64_t F,
                                                               const double *feat, const double *gamma, double w,
                                                               double *post, double *mom) {
    for (int64_t k = 0; k < K; k++) {
        double acc[MOMENTS_MAX_F];
        double *row = mom + k * F;
        for (int64_t f = 0; f < F; f++) acc[f] = row[f];
        double pk = post[k];
        for (int64_t t = 0; t < L; t++) {
            const double gk = w * gamma[t * KP + k];
            const double *ft = feat + t * F;
            pk += gk;
            for (int64_t f = 0; f < F; f++) acc[f] += gk * ft[f];
        }
        post[k] = pk;
        for (int64_t f = 0; f < F; f++) row[f] = acc[f];
    }
}

#define DEFINE_MOMENTS(F_)                                                                                        \
    MULTIVERSION __attribute__((optimize("fp-contract=off", "no-tree-loop-vectorize"))) static void moments_f##F_(                          \
        int64_t L, int64_t K, int64_t KP, const double *feat, const double *gamma, double w, double *post,         \
        double *mom) {                                                                                            \
        moments_impl(L, K, KP, F_, feat, gamma, w, post, mom);                                                    \
    }
DEFINE_MOMENTS(2) DEFINE_MOMENTS(4) DEFINE_MOMENTS(5) DEFINE_MOMENTS(6) DEFINE_MOMENTS(8) DEFINE_MOMENTS(9)
DEFINE_MOMENTS(10) DEFINE_MOMENTS(12) DEFINE_MOMENTS(14) DEFINE_MOMENTS(16)

/* The same sums for any F (the sums of a state in memory). */
MULTIVERSION __attribute__((optimize("fp-contract=off", "no-tree-loop-vectorize")))
static void moments_fn(int64_t L, int64_t K, int64_t KP, int64_t F, const double *feat, const double *gamma, double w,
                       double *post, double *mom) {
    for (int64_t k = 0; k < K; k++) {
        double *row = mom + k * F;
        for (int64_t t = 0; t < L; t++) {
            const double gk = w * gamma[t * KP + k];
            post[k] += gk;
            for (int64_t f = 0; f < F; f++) row[f] += gk * feat[t * F + f];
        }
    }
}

static void add_moments(int64_t L, int64_t K, int64_t KP, int64_t F, const double *feat, const double *gamma, double w,
                        double *post, double *mom) {
    switch (F) {
#define MOMENTS_CASE(F_) case F_: moments_f##F_(L, K, KP, feat, gamma, w, post, mom); break;
    MOMENTS_CASE(2) MOMENTS_CASE(4) MOMENTS_CASE(5) MOMENTS_CASE(6) MOMENTS_CASE(8) MOMENTS_CASE(9)
    MOMENTS_CASE(10) MOMENTS_CASE(12) MOMENTS_CASE(14) MOMENTS_CASE(16)
#undef MOMENTS_CASE
    default: moments_fn(L, K, KP, F, feat, gamma, w, post, mom);
    }
}

/* ------------------------------------------------------------------- fused Gaussian E-step, 4 pairs per vector */
/* The E-step of many (sequence, model) pairs, four pairs to a vector (each lane its own pair and model): the
 * emissions in the difference form, divided by each frame's best state as in gauss_emissions, the scaled forward
 * pass rescaled by exact powers of two (every frame's scale is 1, or 2^-e bringing the mass into [1/2, 1); frame 0
 * always), the backward pass with the underflow bound of DEFINE_CHAIN_IMPL (alpha-hat_t . beta-hat_t = 1 holds for
 * any scales), the posteriors, expected transitions and moments of each pair summed over its frames. A lane past
 * its sequence's end is frozen (nothing is added). BAND2 = 1: every transition of every lane goes from state j - 1
 * or j to j (2 K products per step instead of K^2).
 *
 * Per-lane parameters (ep_t, [*][4] each): the log normalisers g [K], start [K], fin [K] (end, or 1), the chain
 * (A [K, K], or stay [K] = A_jj and up [K] = A_{j-1, j}), diagonal densities as g_k - sum_d (x_d sq_dk + nms_dk)^2
 * (sq = sqrt(0.5 / var), nms = -(mu - c) sq) or full ones by forward substitution (mu - c [K, D], the Cholesky
 * factors [K, D, D], their inverse diagonal [K, D]). Frames xb [Tb, D, 4] are centred on each lane's model centre.
 * Work (ev): b [Tb, K], alpha [Tb, K], scale [Tb]. Outputs per lane l: ll[l] (complete log-likelihood), flag[l]
 * (1: the pass failed or the bound exceeds tol; nothing usable), start [K][4] (gamma_0), xi [K * K][4], post [K][4],
 * mom [F * K][4] (sum_t gamma_t(k) feat_t(f), features as frame_features). */
typedef struct {
    ev *g, *start, *fin, *A, *stay, *up, *sq, *nms, *mu, *chol, *idg;
} ep_t;

static inline __attribute__((always_inline)) ev load_ev(const double *p) { ev v; memcpy(&v, p, sizeof v); return v; }

/* The sum (MAX = 0) or the maximum (MAX = 1) of v[0..K) by pairs, a tree of depth ceil(log2 K) instead of a chain of
 * K - 1 steps: the forward pass's per-frame dependency chain runs through the sum of the new mass. The maximum ignores
 * a NaN only where a chain would not (a NaN density flags its pair either way). */
static inline __attribute__((always_inline)) ev tree_ev(const ev *v, const int64_t K, const int MAX) {
    ev p[LANES_MAX_K] = {0};
    _Pragma("GCC unroll 32")
    for (int64_t k = 0; k < K; k++) p[k] = v[k];
    _Pragma("GCC unroll 6")
    for (int64_t w = 1; w < K; w *= 2) {
        _Pragma("GCC unroll 32")
        for (int64_t i = 0; i + w < K; i += 2 * w) p[i] = MAX ? esel(p[i + w] > p[i], p[i + w], p[i]) : p[i] + p[i + w];
    }
    return p[0];
}

/* One frame t of the forward pass of estep_lanes_impl (MASKED = 0: every lane is inside its sequence). */
static inline __attribute__((always_inline)) void estep_forward_frame(
    int64_t t, const int MASKED, const int64_t K, int64_t D, int full, const int BAND2, const double *xb,
    const ep_t *ep, ev Lv, ev *bst, ev *ast, ev *sst, ev *shift, evi *E, evi *bad) {
    const ev *al = ast + (t ? t - 1 : 0) * K; /* alpha-hat of the previous frame */
    ev *an = ast + t * K;
    ev lb[LANES_MAX_K], nw[LANES_MAX_K], z[16];
    const double *xt = xb + t * D * EL;
    const evi act = MASKED ? (evi)((ev){0} + (double)t < Lv) : ((evi){0} - 1);
    if (!full) {
        _Pragma("GCC unroll 16")
        for (int64_t k = 0; k < K; k++) lb[k] = ep->g[k];
        for (int64_t d = 0; d < D; d++) {
            const ev xd = load_ev(xt + d * EL);
            const ev *sqd = ep->sq + d * K, *nmd = ep->nms + d * K;
            _Pragma("GCC unroll 16")
            for (int64_t k = 0; k < K; k++) {
                const ev e = xd * sqd[k] + nmd[k];
                lb[k] -= e * e;
            }
        }
    } else {
        _Pragma("GCC unroll 16")
        for (int64_t k = 0; k < K; k++) {
            const ev *mu = ep->mu + k * D, *Lk = ep->chol + k * D * D, *id = ep->idg + k * D;
            ev acc = {0};
            for (int64_t i = 0; i < D; i++) {
                ev zi = load_ev(xt + i * EL) - mu[i];
                for (int64_t j = 0; j < i; j++) zi -= Lk[i * D + j] * z[j];
                zi *= id[i];
                z[i] = zi;
                acc += zi * zi;
            }
            lb[k] = ep->g[k] - (0.5 * LOG2E) * acc;
        }
    }
    const ev ninf = (ev){0} - INFINITY;
    /* a NaN density (an expansion that overflowed) makes the pair's likelihood NaN: it is flagged and recomputed by
     * the one-pair path, which counts such densities as zero */
    ev mx = tree_ev(lb, K, 1);
    mx = esel(mx == ninf, (ev){0}, mx);
    *shift += MASKED ? esel(act, mx, (ev){0}) : mx;
    ev *bt = bst + t * K;
    _Pragma("GCC unroll 16")
    for (int64_t k = 0; k < K; k++) bt[k] = exp2_ev(lb[k] - mx);
    ev s = {0};
    if (t == 0) {
        _Pragma("GCC unroll 16")
        for (int64_t k = 0; k < K; k++) nw[k] = ep->start[k] * bt[k];
    } else if (BAND2) {
        nw[0] = ep->stay[0] * al[0] * bt[0];
        _Pragma("GCC unroll 16")
        for (int64_t j = 1; j < K; j++) nw[j] = (ep->up[j] * al[j - 1] + ep->stay[j] * al[j]) * bt[j];
    } else {
        _Pragma("GCC unroll 16")
        for (int64_t j = 0; j < K; j++) nw[j] = (ev){0};
        _Pragma("GCC unroll 16")
        for (int64_t i = 0; i < K; i++) {
            const ev a = al[i], *row = ep->A + i * K;
            _Pragma("GCC unroll 16")
            for (int64_t j = 0; j < K; j++) nw[j] += row[j] * a;
        }
        _Pragma("GCC unroll 16")
        for (int64_t j = 0; j < K; j++) nw[j] *= bt[j];
    }
    s = tree_ev(nw, K, 0);
    const evi lo = ((s < RESCALE_BELOW) | (t == 0 ? ((evi){0} - 1) : (evi){0})) & act;
    *bad |= ~(s >= DBL_MIN) & lo;
    const evi ex = lo & (evi)((((evu)s >> 52) & 0x7ff) - 1022);
    const ev scale = (ev)((1023 - ex) << 52);
    _Pragma("GCC unroll 16")
    for (int64_t k = 0; k < K; k++) an[k] = MASKED ? esel(act, nw[k] * scale, al[k]) : nw[k] * scale;
    *E += ex;
    sst[t] = scale;
}

/* One frame t of the backward pass of estep_lanes_impl; returns 1 at frame 0 (the pass is done). */
static inline __attribute__((always_inline)) void estep_backward_frame(
    int64_t t, const int MASKED, const int64_t K, int64_t D, int64_t F, int full, const int BAND2, const double *xb,
    const ep_t *ep, ev Lv, const ev *bst, const ev *ast, const ev *sst, ev *be, ev *bound, ev *xd, ev *xu,
    ev *o_start, ev *o_xi, ev *o_post, ev *o_mom) {
    ev nw[LANES_MAX_K], ft[16 + 16 * 17 / 2];
    const evi act = MASKED ? (evi)((ev){0} + (double)t < Lv) : ((evi){0} - 1);
    const ev *at = ast + t * K;
    ev mb = be[0];
    _Pragma("GCC unroll 16")
    for (int64_t k = 1; k < K; k++) mb = esel(be[k] > mb, be[k], mb);
    *bound += MASKED ? esel(act, mb * sst[t], (ev){0}) : mb * sst[t];
    const double *xt = xb + t * D * EL;
    for (int64_t d = 0; d < D; d++) ft[d] = load_ev(xt + d * EL);
    if (full) {
        int64_t f = D;
        for (int64_t i = 0; i < D; i++)
            for (int64_t j = i; j < D; j++) ft[f++] = ft[i] * ft[j];
    } else {
        for (int64_t d = 0; d < D; d++) ft[D + d] = ft[d] * ft[d];
    }
    ev gk[LANES_MAX_K];
    _Pragma("GCC unroll 16")
    for (int64_t k = 0; k < K; k++) {
        gk[k] = MASKED ? esel(act, at[k] * be[k], (ev){0}) : at[k] * be[k];
        o_post[k] += gk[k];
    }
    for (int64_t f = 0; f < F; f++) { /* o_mom [F][K] here (states innermost: unrolled) */
        const ev x = ft[f];
        ev *mf = o_mom + f * K;
        _Pragma("GCC unroll 16")
        for (int64_t k = 0; k < K; k++) mf[k] += gk[k] * x;
    }
    if (t == 0) {
        _Pragma("GCC unroll 16")
        for (int64_t k = 0; k < K; k++) o_start[k] = gk[k];
        return;
    }
    const ev *bt = bst + t * K, *ap = ast + (t - 1) * K;
    const ev it = sst[t];
    _Pragma("GCC unroll 16")
    for (int64_t k = 0; k < K; k++) nw[k] = MASKED ? esel(act, be[k] * (bt[k] * it), (ev){0}) : be[k] * (bt[k] * it);
    if (BAND2) {
        _Pragma("GCC unroll 16")
        for (int64_t i = 0; i < K; i++) xd[i] += ap[i] * nw[i];
        _Pragma("GCC unroll 16")
        for (int64_t i = 0; i + 1 < K; i++) xu[i] += ap[i] * nw[i + 1];
        _Pragma("GCC unroll 16")
        for (int64_t i = 0; i + 1 < K; i++) {
            const ev v = ep->stay[i] * nw[i] + ep->up[i + 1] * nw[i + 1];
            be[i] = MASKED ? esel(act, v, be[i]) : v;
        }
        be[K - 1] = MASKED ? esel(act, ep->stay[K - 1] * nw[K - 1], be[K - 1]) : ep->stay[K - 1] * nw[K - 1];
    } else {
        _Pragma("GCC unroll 16")
        for (int64_t i = 0; i < K; i++) {
            const ev a = ap[i], *row = ep->A + i * K;
            ev *xr = o_xi + i * K, acc = {0};
            _Pragma("GCC unroll 16")
            for (int64_t j = 0; j < K; j++) { xr[j] += a * nw[j]; acc += row[j] * nw[j]; }
            be[i] = MASKED ? esel(act, acc, be[i]) : acc;
        }
    }
}

static inline __attribute__((always_inline)) void estep_lanes_impl(
    int64_t Tb, const int64_t K, int64_t D, int64_t F, int full, const int BAND2, const double *xb,
    const int64_t *Lb, const ep_t *ep, ev *work, double tol, double *ll, int *flag, ev *o_start, ev *o_xi,
    ev *o_post, ev *o_mom) {
    ev *bst = work, *ast = bst + Tb * K, *sst = ast + Tb * K;
    ev be[LANES_MAX_K], xd[LANES_MAX_K], xu[LANES_MAX_K];
    ev Lv, shift = {0}, bound = {0};
    evi E = {0}, bad = {0};
    int64_t Lmin = Lb[0];
    for (int l = 0; l < EL; l++) { Lv[l] = (double)Lb[l]; Lmin = Lb[l] < Lmin ? Lb[l] : Lmin; }
    for (int64_t t = 0; t < Lmin; t++)
        estep_forward_frame(t, 0, K, D, full, BAND2, xb, ep, Lv, bst, ast, sst, &shift, &E, &bad);
    for (int64_t t = Lmin; t < Tb; t++)
        estep_forward_frame(t, 1, K, D, full, BAND2, xb, ep, Lv, bst, ast, sst, &shift, &E, &bad);
    const ev *al = ast + (Tb - 1) * K; /* each lane's last frame (frozen past its end) */
    ev c_end = {0};
    _Pragma("GCC unroll 16")
    for (int64_t k = 0; k < K; k++) c_end += al[k] * ep->fin[k];
    const ev ie = 1.0 / c_end;
    _Pragma("GCC unroll 16")
    for (int64_t k = 0; k < K; k++) { be[k] = ep->fin[k] * ie; xd[k] = (ev){0}; xu[k] = (ev){0}; }
    _Pragma("GCC unroll 16")
    for (int64_t q = 0; q < K * K; q++) o_xi[q] = (ev){0};
    _Pragma("GCC unroll 16")
    for (int64_t q = 0; q < K; q++) o_post[q] = (ev){0};
    _Pragma("GCC unroll 16")
    for (int64_t q = 0; q < K * F; q++) o_mom[q] = (ev){0};
    for (int64_t t = Tb - 1; t >= Lmin; t--)
        estep_backward_frame(t, 1, K, D, F, full, BAND2, xb, ep, Lv, bst, ast, sst, be, &bound, xd, xu, o_start, o_xi,
                             o_post, o_mom);
    for (int64_t t = Lmin - 1; t >= 0; t--)
        estep_backward_frame(t, 0, K, D, F, full, BAND2, xb, ep, Lv, bst, ast, sst, be, &bound, xd, xu, o_start, o_xi,
                             o_post, o_mom);
    if (BAND2) { /* the two diagonals in the [K, K] layout, times A */
        _Pragma("GCC unroll 16")
        for (int64_t i = 0; i < K; i++) {
            o_xi[i * K + i] = xd[i] * ep->stay[i];
            if (i + 1 < K) o_xi[i * K + i + 1] = xu[i] * ep->up[i + 1];
        }
    } else {
        _Pragma("GCC unroll 16")
        for (int64_t q = 0; q < K * K; q++) o_xi[q] *= ep->A[q];
    }
    bound *= underflow_unit(K);
    for (int l = 0; l < EL; l++) {
        const double lr = (double)E[l] * 0.6931471805599453 + log(c_end[l]);
        ll[l] = lr + shift[l] * 0.6931471805599453;
        flag[l] = !(!bad[l] && c_end[l] > 0.0 && isfinite(lr) && bound[l] <= tol);
    }
}

#define DEFINE_ESTEP(K_)                                                                                          \
    MULTIVERSION static void estep_d##K_(int64_t Tb, int64_t D, int64_t F, int full, const double *xb,             \
                                         const int64_t *Lb, const ep_t *ep, ev *work, double tol, double *ll,      \
                                         int *flag, ev *o_start, ev *o_xi, ev *o_post, ev *o_mom) {                \
        estep_lanes_impl(Tb, K_, D, F, full, 0, xb, Lb, ep, work, tol, ll, flag, o_start, o_xi, o_post, o_mom);    \
    }                                                                                                             \
    MULTIVERSION static void estep_b##K_(int64_t Tb, int64_t D, int64_t F, int full, const double *xb,             \
                                         const int64_t *Lb, const ep_t *ep, ev *work, double tol, double *ll,      \
                                         int *flag, ev *o_start, ev *o_xi, ev *o_post, ev *o_mom) {                \
        estep_lanes_impl(Tb, K_, D, F, full, 1, xb, Lb, ep, work, tol, ll, flag, o_start, o_xi, o_post, o_mom);    \
    }
DEFINE_ESTEP(1) DEFINE_ESTEP(2) DEFINE_ESTEP(3) DEFINE_ESTEP(4) DEFINE_ESTEP(5) DEFINE_ESTEP(6) DEFINE_ESTEP(7)
DEFINE_ESTEP(8) DEFINE_ESTEP(9) DEFINE_ESTEP(10) DEFINE_ESTEP(11) DEFINE_ESTEP(12) DEFINE_ESTEP(13)
DEFINE_ESTEP(14) DEFINE_ESTEP(15) DEFINE_ESTEP(16)

MULTIVERSION static void estep_lanes_dense(int64_t Tb, int64_t K, int64_t D, int64_t F, int full, const double *xb,
                                           const int64_t *Lb, const ep_t *ep, ev *work, double tol, double *ll,
                                           int *flag, ev *o_start, ev *o_xi, ev *o_post, ev *o_mom) {
    estep_lanes_impl(Tb, K, D, F, full, 0, xb, Lb, ep, work, tol, ll, flag, o_start, o_xi, o_post, o_mom);
}

MULTIVERSION static void estep_lanes_band(int64_t Tb, int64_t K, int64_t D, int64_t F, int full, const double *xb,
                                          const int64_t *Lb, const ep_t *ep, ev *work, double tol, double *ll,
                                          int *flag, ev *o_start, ev *o_xi, ev *o_post, ev *o_mom) {
    estep_lanes_impl(Tb, K, D, F, full, 1, xb, Lb, ep, work, tol, ll, flag, o_start, o_xi, o_post, o_mom);
}

/* The instance for the block: fixed K up to 16 (loops over states unrolled), dense or banded. */
static void estep_block(int64_t Tb, int64_t K, int64_t D, int64_t F, int full, int banded, const double *xb,
                        const int64_t *Lb, const ep_t *ep, ev *work, double tol, double *ll, int *flag, ev *o_start,
                        ev *o_xi, ev *o_post, ev *o_mom) {
    switch (K * 2 + (banded != 0)) {
#define ESTEP_CASE(K_) case 2 * K_: estep_d##K_(Tb, D, F, full, xb, Lb, ep, work, tol, ll, flag, o_start, o_xi, o_post, o_mom); break; \
                       case 2 * K_ + 1: estep_b##K_(Tb, D, F, full, xb, Lb, ep, work, tol, ll, flag, o_start, o_xi, o_post, o_mom); break;
    ESTEP_CASE(1) ESTEP_CASE(2) ESTEP_CASE(3) ESTEP_CASE(4) ESTEP_CASE(5) ESTEP_CASE(6) ESTEP_CASE(7) ESTEP_CASE(8)
    ESTEP_CASE(9) ESTEP_CASE(10) ESTEP_CASE(11) ESTEP_CASE(12) ESTEP_CASE(13) ESTEP_CASE(14) ESTEP_CASE(15)
    ESTEP_CASE(16)
#undef ESTEP_CASE
    default:
        (banded ? estep_lanes_band : estep_lanes_dense)(Tb, K, D, F, full, xb, Lb, ep, work, tol, ll, flag, o_start,
                                                        o_xi, o_post, o_mom);
    }
}

/* The per-lane parameters of one block of four pairs (pairs q[4], models owner[q]) into ep (storage: buf). */
static void estep_lanes_params(const int64_t *q, const int64_t *owner, const chains_t *cs, const gauss_t *gs,
                               const double *center, int banded, ep_t *ep) {
    const int64_t K = cs->K, KP = cs->KP, D = gs->D;
    for (int l = 0; l < EL; l++) {
        const int64_t m = owner[q[l]];
        const chain_t *ch = cs->c + m;
        const double *c = center ? center + m * D : NULL, *mean = gs->mean + m * K * D, *hp = gs->hp + m * K * D;
        for (int64_t k = 0; k < K; k++) {
            ep->g[k][l] = gs->g[m * K + k] * LOG2E; /* log2 units (exp2_ev) */
            ep->start[k][l] = ch->start[k];
            ep->fin[k][l] = ch->fin[k];
        }
        if (banded)
            for (int64_t j = 0; j < K; j++) {
                ep->stay[j][l] = ch->A[j * KP + j];
                ep->up[j][l] = j ? ch->A[(j - 1) * KP + j] : 0.0;
            }
        else
            for (int64_t i = 0; i < K; i++)
                for (int64_t j = 0; j < K; j++) ep->A[i * K + j][l] = ch->A[i * KP + j];
        if (!gs->full)
            for (int64_t k = 0; k < K; k++)
                for (int64_t d = 0; d < D; d++) {
                    const double sq = sqrt(hp[k * D + d] * LOG2E);
                    ep->sq[d * K + k][l] = sq;
                    ep->nms[d * K + k][l] = -((mean[k * D + d] - (c ? c[d] : 0.0)) * sq);
                }
        else
            for (int64_t k = 0; k < K; k++) {
                const double *Lk = gs->chol + (m * K + k) * D * D;
                for (int64_t i = 0; i < D; i++) {
                    ep->mu[k * D + i][l] = mean[k * D + i] - (c ? c[i] : 0.0);
                    ep->idg[k * D + i][l] = hp[k * D + i];
                    for (int64_t j = 0; j < D; j++) ep->chol[(k * D + i) * D + j][l] = Lk[i * D + j];
                }
            }
    }
}

/* The E-step of B pairs, four to a vector (estep_lanes_impl), into per-pair sums: start [B, K], xi [B, K, K],
 * post [B, K], mom [B, K, F], ll [B]. The pairs a block's bound does not vouch for are recomputed one by one
 * (fb_pair, then the exact log-space posteriors). 0 when out of memory. */
static int estep_lanes(int64_t B, int64_t T, int64_t D, int64_t F, const double *X, const int64_t *len,
                       const int64_t *owner, const double *center, const chains_t *cs, const gauss_t *gs,
                       pair_scratch_t *s, double *feat, double tol, double *p_start, double *p_xi, double *p_post,
                       double *p_mom, double *p_ll) {
    const int64_t K = cs->K, KP = cs->KP, full = gs->full;
    const int64_t NB = (B + EL - 1) / EL;
    const int64_t n_par = 3 * K + K * K + 2 * K + (full ? K * D * (D + 2) : 2 * K * D);
    int64_t *order = (int64_t *)malloc(sizeof(int64_t) * (size_t)(NB * EL) + sizeof(int) * (size_t)B + (size_t)cs->M);
    ev *mem = (ev *)aligned_alloc(64, sizeof(ev) * (size_t)(n_par + T * D + T * (2 * K + 1) + K + K * K + K + K * F));
    if (!order || !mem) { free(order); free(mem); return 0; }
    int *p_flag = (int *)(order + NB * EL);
    char *m_band = (char *)(p_flag + B);
    ep_t ep;
    ev *q = mem;
    ep.g = q; q += K; ep.start = q; q += K; ep.fin = q; q += K; ep.A = q; q += K * K;
    ep.stay = q; q += K; ep.up = q; q += K;
    if (full) { ep.mu = q; q += K * D; ep.idg = q; q += K * D; ep.chol = q; q += K * D * D; ep.sq = ep.nms = NULL; }
    else { ep.sq = q; q += K * D; ep.nms = q; q += K * D; ep.mu = ep.idg = ep.chol = NULL; }
    double *xb = (double *)q; q += T * D;
    ev *work = q; q += T * (2 * K + 1);
    ev *o_start = q; q += K;
    ev *o_xi = q; q += K * K;
    ev *o_post = q; q += K;
    ev *o_mom = q;
    /* the pairs by decreasing length (stable), idle lanes repeating the last one */
    for (int64_t b = 0; b < B; b++) order[b] = b;
    for (int64_t i = 1; i < B; i++) { /* insertion sort: lengths are mostly equal */
        const int64_t v = order[i];
        int64_t j = i;
        while (j > 0 && len[order[j - 1]] < len[v]) { order[j] = order[j - 1]; j--; }
        order[j] = v;
    }
    for (int64_t i = B; i < NB * EL; i++) order[i] = order[B - 1];
    for (int64_t m = 0; m < cs->M; m++) m_band[m] = (char)band2(cs->c + m);
    for (int64_t blk = 0; blk < NB; blk++) {
        const int64_t *qb = order + blk * EL;
        int64_t Lb[EL];
        int banded = 1;
        for (int l = 0; l < EL; l++) {
            Lb[l] = len[qb[l]];
            banded &= m_band[owner[qb[l]]];
        }
        const int64_t Tb = Lb[0];
        estep_lanes_params(qb, owner, cs, gs, center, banded, &ep);
        for (int l = 0; l < EL; l++) {
            const int64_t b = qb[l], L = Lb[l], m = owner[b];
            const double *x = X + b * T * D, *c = center ? center + m * D : NULL;
            double cd[16];
            for (int64_t d = 0; d < D; d++) cd[d] = c ? c[d] : 0.0;
            for (int64_t t = 0; t < L; t++)
                for (int64_t d = 0; d < D; d++) xb[(t * D + d) * EL + l] = x[t * D + d] - cd[d];
            for (int64_t t = L; t < Tb; t++)
                for (int64_t d = 0; d < D; d++) xb[(t * D + d) * EL + l] = 0.0;
        }
        double ll8[EL];
        int fl8[EL];
        estep_block(Tb, K, D, F, full, banded, xb, Lb, &ep, work, tol, ll8, fl8, o_start, o_xi, o_post, o_mom);
        for (int l = 0; l < EL && blk * EL + l < B; l++) {
            const int64_t b = qb[l];
            p_flag[b] = fl8[l];
            if (fl8[l]) continue; /* recomputed below */
            p_ll[b] = ll8[l];
            for (int64_t k = 0; k < K; k++) { p_start[b * K + k] = o_start[k][l]; p_post[b * K + k] = o_post[k][l]; }
            for (int64_t i = 0; i < K * K; i++) p_xi[b * K * K + i] = o_xi[i][l];
            for (int64_t k = 0; k < K; k++)
                for (int64_t f = 0; f < F; f++) p_mom[(b * K + k) * F + f] = o_mom[f * K + k][l];
        }
    }
    for (int64_t b = 0; b < B; b++) {
        if (!p_flag[b]) continue;
        const int64_t m = owner[b], L = len[b];
        const double *x = X + b * T * D, *c = center ? center + m * D : NULL;
        const chain_t *ch = cs->c + m;
        double shift = gauss_emissions(L, x, c, gs, m, NULL, s->b, KP, s->work);
        int flag;
        double ll = fb_pair(L, ch, s->b, tol, s, &flag);
        if (flag) {
            gauss_emissions(L, x, c, gs, m, s->logb, s->b, KP, s->work);
            ll = fb_log_padded(L, K, KP, ch, s->logb, s);
        } else {
            ll += shift;
        }
        p_ll[b] = ll;
        for (int64_t k = 0; k < K; k++) p_start[b * K + k] = s->gamma[k];
        for (int64_t i = 0; i < K; i++)
            for (int64_t j = 0; j < K; j++) p_xi[(b * K + i) * K + j] = s->xi[i * KP + j];
        memset(p_post + b * K, 0, sizeof(double) * (size_t)K);
        memset(p_mom + b * K * F, 0, sizeof(double) * (size_t)(K * F));
        frame_features(L, D, F, full, x, c, feat);
        add_moments(L, K, KP, F, feat, s->gamma, 1.0, p_post + b * K, p_mom + b * K * F);
    }
    free(order);
    free(mem);
    return 1;
}

/* ------------------------------------------------------------------------- fused Gaussian E-step */
/* gauss_estep(B, T, D, K, M, X [B, T, D], len [B], owner [B], weight [B], log_start, log_trans, log_end or 0,
 *             means, cov, full, center [M, D] or 0, tol,
 *             out start [M, K], trans [M, K, K], post [M, K], obs [M, K, D], obs2 [M, K, D] or [M, K, D, D],
 *             loglik [M], wsum [M])
 * Expected sufficient statistics of Baum-Welch (cimodel.hmm.em.e_step) of B weighted sequences, each under its
 * model, moments about the model's centre: the fused emissions, the scaled forward-backward with its underflow
 * bound and the exact log-space posteriors for the pairs it flags. Outputs are overwritten. */
static PyObject *py_gauss_estep(PyObject *self, PyObject *args) {
    long long B, T, D, K, M;
    unsigned long long px, plen, powner, pw, pls, plt, ple, pmean, pcov, pcenter;
    unsigned long long ostart, otrans, opost, oobs, oobs2, oll, owsum;
    int full, lanes;
    double tol;
    if (!PyArg_ParseTuple(args, "LLLLLKKKKKKKKKiKdKKKKKKKi", &B, &T, &D, &K, &M, &px, &plen, &powner, &pw, &pls,
                          &plt, &ple, &pmean, &pcov, &full, &pcenter, &tol, &ostart, &otrans, &opost, &oobs,
                          &oobs2, &oll, &owsum, &lanes))
        return NULL;
    if (lanes && (K > LANES_MAX_K || D > 16)) {
        PyErr_SetString(PyExc_ValueError, "gauss_estep with lanes: K <= 32, D <= 16");
        return NULL;
    }
    const double *X = (const double *)px, *wts = (const double *)pw, *center = (const double *)pcenter;
    const int64_t *len = (const int64_t *)plen, *owner = (const int64_t *)powner;
    double *s_start = (double *)ostart, *s_trans = (double *)otrans, *s_post = (double *)opost;
    double *s_obs = (double *)oobs, *s_obs2 = (double *)oobs2, *s_ll = (double *)oll, *s_w = (double *)owsum;
    const int64_t F = full ? D + D * (D + 1) / 2 : 2 * D; /* moments: x_d, then x_d^2 or x_i x_j (i <= j) */
    fused_t f;
    if (!fused_setup(&f, M, T, D, K, pls, plt, ple, pmean, pcov, full)) return PyErr_NoMemory();
    /* sums, then features, then (lanes) the per-pair sums */
    const int64_t per_pair = lanes ? K + K * K + K + K * F + 1 : 0;
    double *mom = (double *)calloc((size_t)(M * K * F + T * F + B * per_pair), sizeof(double));
    if (!mom) { fused_free(&f); return PyErr_NoMemory(); }
    double *p_start = mom + M * K * F + T * F, *p_xi = p_start + B * K, *p_post = p_xi + B * K * K;
    double *p_mom = p_post + B * K, *p_ll = p_mom + B * K * F;
    int oom = 0;
    chains_t cs = f.cs;
    gauss_t gs = f.gs;
    pair_scratch_t s = f.s;
    double *feat = mom + M * K * F;
    const int64_t KP = cs.KP;
    Py_BEGIN_ALLOW_THREADS
    memset(s_start, 0, sizeof(double) * (size_t)(M * K));
    memset(s_trans, 0, sizeof(double) * (size_t)(M * K * K));
    memset(s_post, 0, sizeof(double) * (size_t)(M * K));
    memset(s_ll, 0, sizeof(double) * (size_t)M);
    memset(s_w, 0, sizeof(double) * (size_t)M);
    if (lanes) {
        oom = !estep_lanes(B, T, D, F, X, len, owner, center, &cs, &gs, &s, feat, tol, p_start, p_xi, p_post, p_mom,
                           p_ll);
        for (int64_t q = 0; q < B && !oom; q++) { /* in the order of the pairs, as the loop below */
            const int64_t m = owner[q];
            const double wq = wts[q];
            s_w[m] += wq;
            s_ll[m] += wq * p_ll[q];
            for (int64_t k = 0; k < K; k++) {
                s_start[m * K + k] += wq * p_start[q * K + k];
                s_post[m * K + k] += wq * p_post[q * K + k];
            }
            for (int64_t i = 0; i < K * K; i++) s_trans[m * K * K + i] += wq * p_xi[q * K * K + i];
            for (int64_t i = 0; i < K * F; i++) mom[m * K * F + i] += wq * p_mom[q * K * F + i];
        }
    }
    for (int64_t q = 0; q < B && !lanes; q++) {
        const int64_t m = owner[q], L = len[q];
        const double *x = X + q * T * D, *c = center ? center + m * D : NULL;
        const chain_t *ch = cs.c + m;
        const double wq = wts[q];
        double shift = gauss_emissions(L, x, c, &gs, m, NULL, s.b, KP, s.work);
        int flag;
        double ll = fb_pair(L, ch, s.b, tol, &s, &flag);
        if (flag) { /* the exact log-space posteriors, on the log densities */
            gauss_emissions(L, x, c, &gs, m, s.logb, s.b, KP, s.work);
            ll = fb_log_padded(L, K, KP, ch, s.logb, &s);
        } else {
            ll += shift;
        }
        s_w[m] += wq;
        s_ll[m] += wq * ll;
        for (int64_t k = 0; k < K; k++) s_start[m * K + k] += wq * s.gamma[k];
        for (int64_t i = 0; i < K; i++)
            for (int64_t j = 0; j < K; j++) s_trans[(m * K + i) * K + j] += wq * s.xi[i * KP + j];
        frame_features(L, D, F, full, x, c, feat);
        add_moments(L, K, KP, F, feat, s.gamma, wq, s_post + m * K, mom + m * K * F);
    }
    for (int64_t mk = 0; mk < M * K; mk++) {
        const double *row = mom + mk * F;
        for (int64_t d = 0; d < D; d++) s_obs[mk * D + d] = row[d];
        if (full) {
            double *o2 = s_obs2 + mk * D * D;
            int64_t f = D;
            for (int64_t i = 0; i < D; i++)
                for (int64_t j = i; j < D; j++) { o2[i * D + j] = row[f]; o2[j * D + i] = row[f]; f++; }
        } else {
            for (int64_t d = 0; d < D; d++) s_obs2[mk * D + d] = row[D + d];
        }
    }
    Py_END_ALLOW_THREADS
    free(mom);
    fused_free(&f);
    if (oom) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------------- frame statistics of a batch */
/* frame_stats(B, T, D, M, X [B, T, D], len [B], owner [B], w [B], center [M, D], worst [M], count [M], mode)
 * mode 1: center = each model's weighted mean frame (cimodel.hmm.em.frame_centers); then, both modes,
 * worst[m] = the largest |x_d - center_d| over model m's frames (NaN when one is NaN) and count[m] = its number
 * of frames (cimodel.hmm.em.check_magnitude). */
static PyObject *py_frame_stats(PyObject *self, PyObject *args) {
    long long B, T, D, M;
    unsigned long long px, plen, powner, pw, pcenter, pworst, pcount;
    int mode;
    if (!PyArg_ParseTuple(args, "LLLLKKKKKKKi", &B, &T, &D, &M, &px, &plen, &powner, &pw, &pcenter, &pworst,
                          &pcount, &mode))
        return NULL;
    const double *X = (const double *)px, *w = (const double *)pw;
    const int64_t *len = (const int64_t *)plen, *owner = (const int64_t *)powner;
    double *center = (double *)pcenter, *worst = (double *)pworst, *count = (double *)pcount;
    double *acc = (double *)calloc((size_t)(M * (D + 2)), sizeof(double));
    if (!acc) return PyErr_NoMemory();
    double *wsum = acc + M * D;
    int *nan = (int *)(wsum + M);
    Py_BEGIN_ALLOW_THREADS
    for (int64_t m = 0; m < M; m++) { worst[m] = -INFINITY; count[m] = 0.0; }
    if (mode == 1) {
        for (int64_t b = 0; b < B; b++) {
            const int64_t m = owner[b], L = len[b];
            const double *x = X + b * T * D;
            double *a = acc + m * D;
            for (int64_t t = 0; t < L; t++)
                for (int64_t d = 0; d < D; d++) a[d] += w[b] * x[t * D + d];
            wsum[m] += w[b] * (double)L;
        }
        for (int64_t m = 0; m < M; m++) {
            const double c = wsum[m] > DBL_MIN ? wsum[m] : DBL_MIN;
            for (int64_t d = 0; d < D; d++) center[m * D + d] = acc[m * D + d] / c;
        }
    }
    for (int64_t b = 0; b < B; b++) {
        const int64_t m = owner[b], L = len[b];
        const double *x = X + b * T * D, *c = center + m * D;
        double mx = worst[m];
        int bad = 0;
        for (int64_t t = 0; t < L; t++)
            for (int64_t d = 0; d < D; d++) {
                const double v = fabs(x[t * D + d] - c[d]);
                bad |= v != v;
                mx = v > mx ? v : mx;
            }
        worst[m] = mx;
        nan[m] |= bad;
        count[m] += (double)L;
    }
    for (int64_t m = 0; m < M; m++) if (nan[m]) worst[m] = NAN;
    Py_END_ALLOW_THREADS
    free(acc);
    Py_RETURN_NONE;
}

/* segment_stats(B, T, D, M, K, X [B, T, D], len [B], owner [B], w [B], nstates [M], center [M, D], full,
 *               post [M, K], obs [M, K, D], second [M, K, D] or [M, K, D, D], trans [M, K, K])
 * The hard-assignment moments of a uniform segmentation (cimodel.hmm.init.hard_assignments, state_moments):
 * frame t of a sequence of L frames whose model has k states is in state min(t k / L, k - 1) (integer division);
 * post, obs and second sum w, w (x - c) and w (x - c)^2 (full: the outer product) over each state's frames, c the
 * model's centre, and trans counts w for every step of the hard path. Frames are summed in the order of the
 * PyTorch path (sequence by sequence, frame by frame), so the sums are the same. The outputs are zeroed here. */
static PyObject *py_segment_stats(PyObject *self, PyObject *args) {
    long long B, T, D, M, K;
    unsigned long long px, plen, powner, pw, pks, pcenter, ppost, pobs, psecond, ptrans;
    int full;
    if (!PyArg_ParseTuple(args, "LLLLLKKKKKKiKKKK", &B, &T, &D, &M, &K, &px, &plen, &powner, &pw, &pks, &pcenter,
                          &full, &ppost, &pobs, &psecond, &ptrans))
        return NULL;
    const double *X = (const double *)px, *w = (const double *)pw, *center = (const double *)pcenter;
    const int64_t *len = (const int64_t *)plen, *owner = (const int64_t *)powner, *ks = (const int64_t *)pks;
    double *post = (double *)ppost, *obs = (double *)pobs, *second = (double *)psecond, *trans = (double *)ptrans;
    double *xc = (double *)malloc((size_t)(D > 0 ? D : 1) * sizeof(double));
    if (!xc) return PyErr_NoMemory();
    Py_BEGIN_ALLOW_THREADS
    const int64_t S = full ? D * D : D;
    memset(post, 0, (size_t)(M * K) * sizeof(double));
    memset(obs, 0, (size_t)(M * K * D) * sizeof(double));
    memset(second, 0, (size_t)(M * K * S) * sizeof(double));
    memset(trans, 0, (size_t)(M * K * K) * sizeof(double));
    for (int64_t b = 0; b < B; b++) {
        const int64_t m = owner[b], L = len[b], k = ks[m];
        const double wb = w[b], *c = center + m * D;
        int64_t prev = -1;
        for (int64_t t = 0; t < L; t++) {
            int64_t s = (t * k) / L;
            if (s > k - 1) s = k - 1;
            const int64_t ms = m * K + s;
            const double *x = X + (b * T + t) * D;
            for (int64_t d = 0; d < D; d++) xc[d] = x[d] - c[d];
            post[ms] += wb;
            double *o = obs + ms * D, *q = second + ms * S;
            for (int64_t d = 0; d < D; d++) o[d] += xc[d] * wb;
            if (full) {
                for (int64_t d = 0; d < D; d++) {
                    const double a = xc[d] * wb;
                    for (int64_t e = 0; e < D; e++) q[d * D + e] += a * xc[e];
                }
            } else {
                for (int64_t d = 0; d < D; d++) q[d] += xc[d] * wb * xc[d];
            }
            if (prev >= 0) trans[(m * K + prev) * K + s] += wb;
            prev = s;
        }
    }
    Py_END_ALLOW_THREADS
    free(xc);
    Py_RETURN_NONE;
}

static PyObject *py_lanes_width(PyObject *self, PyObject *noargs) { return PyLong_FromLong(lanes_wide() ? 8 : EL); }

static PyMethodDef methods[] = {
    {"forward", py_forward, METH_VARARGS, "Scaled forward pass of P pairs with an underflow bound."},
    {"forward_backward", py_forward_backward, METH_VARARGS, "Scaled forward-backward posteriors of P pairs."},
    {"viterbi", py_viterbi, METH_VARARGS, "Log-space Viterbi decoding of P pairs."},
    {"forward_log", py_forward_log, METH_VARARGS, "Exact log-space forward pass of P pairs."},
    {"forward_backward_log", py_forward_backward_log, METH_VARARGS, "Exact log-space posteriors of P pairs."},
    {"gauss_score", py_gauss_score, METH_VARARGS, "Exact log-likelihoods of P (sequence, Gaussian HMM) pairs."},
    {"gauss_score_lanes", py_gauss_score_lanes, METH_VARARGS, "Exact log-likelihoods of N sequences x M models."},
    {"gauss_estep", py_gauss_estep, METH_VARARGS, "Baum-Welch sufficient statistics of Gaussian HMMs."},
    {"frame_stats", py_frame_stats, METH_VARARGS, "Per-model mean frame, largest deviation and frame count."},
    {"segment_stats", py_segment_stats, METH_VARARGS, "Moments and path counts of a uniform segmentation."},
    {"lanes_width", py_lanes_width, METH_NOARGS, "Sequences per vector of gauss_score_lanes on this CPU (8 or 4)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels", "Compiled HMM recursions.", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
