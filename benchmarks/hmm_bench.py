"""HMM engine benchmark: cimodel against hmmlearn (and pomegranate if installed), measured in the same run.

    python benchmarks/hmm_bench.py [--repeat 5] [--only a,b,c,d] [--device cuda]

torch (and, through threadpoolctl, numpy's BLAS) is pinned to ONE thread (small HMM workloads swing up to 10x
with 2 threads on 2-core machines). Prints seconds and ratios (peer time / cimodel time; > 1 means cimodel is faster):
(a) score 200 sequences (T=100, D=4) against 50 diag 10-state HMMs: ``HMMBank.log_likelihood``
    versus hmmlearn's per-model ``score(X, lengths)`` with implementation="log" and "scaling";
    target >= 20x over hmmlearn-scaling;
(b) one Baum-Welch fit, 10 states, 20 sequences, 20 iterations, from the same initial parameters (ergodic,
    hmmlearn's default, and left-right, ours; hmmlearn keeps the zeros of a left-right transmat): target no
    slower than hmmlearn-scaling;
(c) 50 models fitted at once (``fit_models``) versus 50 separate ``fit`` calls;
(d) long sequences (hmmlearn's ``test_criterion`` setup: 3-D data from a well-separated model, one sequence of
    T = 2,000 and 10,000 frames, K = 2, 4, 10, diag and full, ergodic): ``score`` and a 10-model ``HMMBank``
    against hmmlearn-scaling's ``score``, and Baum-Welch from the same initial parameters to convergence
    (``n_iter=500``, ``tol=1e-2``, hmmlearn's rule and priors) per iteration, with both iteration counts (each fit
    the best of --repeat fresh starts, fewer once a second is spent);
``--device cuda``: bank scoring of N=1e4 sequences x M=1e3 models (T=100, K=10) and a batched fit of 1e3
    models on the GPU, with peak GPU memory, against the same work on the CPU (a tenth of it, scaled), with the
    CPU's peak resident memory above the start (Linux).
Targets (issue 12): (a) >= 40x, (b) >= 1.5x, (c) >= 10x, (d) score >= 5x and fit >= 1x per iteration.
"""

from __future__ import annotations

import argparse
import logging
import platform
import time

import numpy as np
import torch

try:  # imported before pinning threads: importing pomegranate (apricot/numba) resets torch to all cores
    from pomegranate.distributions import Normal
    from pomegranate.hmm import DenseHMM
except ImportError:
    DenseHMM = None

torch.set_num_threads(1)
try:  # the peers' numpy/scipy BLAS on one thread too (hmmlearn's full-covariance densities call LAPACK)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
except ImportError:
    pass
logging.getLogger("hmmlearn").setLevel(logging.ERROR)  # degenerate fits of the peer at K=10 would flood the table
logging.getLogger("cimodel.hmm").setLevel(logging.ERROR)

from cimodel.hmm import GaussianHMM, HMMBank, fit_models, kernels  # noqa: E402


def best_fit(make, fit, repeat: int, budget: float = 1.0):
    """The best time of ``fit(make())`` over up to ``repeat`` fresh starts, fewer once ``budget`` seconds are spent
    (the long fits are timed once); returns (seconds, the last fitted model)."""
    best, spent = float("inf"), 0.0
    for _ in range(max(1, repeat)):
        model = make()
        t = time.perf_counter()
        fit(model)
        dt = time.perf_counter() - t
        best, spent = min(best, dt), spent + dt
        if spent > budget:
            break
    return best, model


def best_times(fns, repeat: int) -> list[float]:
    """The best time of each of ``fns`` over ``repeat`` runs (after one warm-up each), the functions run by turns: on
    a machine whose speed drifts, every one of them sees the same conditions."""
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, ts in zip(fns, times):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return [min(ts) for ts in times]


def best_of(fn, repeat: int) -> float:
    return best_times([fn], repeat)[0]


def random_models(M: int, K: int, D: int, rng: np.random.Generator, dtype=torch.float64,
                  topology: str = "ergodic") -> list[GaussianHMM]:
    out = []
    for _ in range(M):
        m = GaussianHMM(K, D, topology=topology, dtype=dtype)
        if topology == "ergodic":
            m.startprob_ = rng.dirichlet(np.ones(K))
            m.transmat_ = rng.dirichlet(np.ones(K), size=K)
        else:
            stay = rng.uniform(0.7, 0.95, size=K)
            A = np.diag(stay) + np.diag(1 - stay[:-1], 1)
            A[-1, -1] = 1.0
            m.transmat_ = A
        m.means_ = rng.normal(size=(K, D))
        m.covars_ = rng.uniform(0.5, 2.0, size=(K, D))
        out.append(m)
    return out


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def bench_scoring(repeat: int, topology: str) -> None:
    from hmmlearn import hmm as hl  # noqa: F401

    rng = np.random.default_rng(0)
    K, D, M, N, T = 10, 4, 50, 200, 100
    models = random_models(M, K, D, rng, topology=topology)
    seqs = [torch.tensor(rng.normal(size=(T, D))) for _ in range(N)]
    X = np.concatenate([s.numpy() for s in seqs])
    lengths = [T] * N
    print(f"(a) score N={N} sequences (T={T}, D={D}) against M={M} diag {K}-state {topology} HMMs")
    res = {}
    for dt in (torch.float64, torch.float32):
        bank = HMMBank([m.clone().to(dt) for m in models])
        xs = [s.to(dt) for s in seqs]
        with torch.no_grad():
            res[f"cimodel HMMBank {str(dt)[6:]}"] = best_of(lambda: bank.log_likelihood(xs), repeat)
    hms = [m.to_hmmlearn() for m in models]
    for impl in ("log", "scaling"):
        for h in hms:
            h.implementation = impl
        res[f"hmmlearn score() x{M} ({impl})"] = best_of(lambda: [h.score(X, lengths) for h in hms], max(1, repeat // 2))
    if DenseHMM is not None:
        res.update(_pomegranate_scoring(models, np.stack([s.numpy() for s in seqs]), repeat))
    else:
        print("    pomegranate not installed: skipped (pip install pomegranate)")
    base = res["cimodel HMMBank float64"]
    for k, v in res.items():
        print(f"    {k:<40s} {v * 1e3:9.1f} ms   ratio vs cimodel float64: {v / base:6.2f}")
    print(f"    -> cimodel float64 is {res['hmmlearn score() x50 (scaling)'] / base:.1f}x faster than hmmlearn-scaling (target >= 40x)")


def _pomegranate_scoring(models, X3: np.ndarray, repeat: int) -> dict[str, float]:
    f32 = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731  (pomegranate works in float32)
    peers = []
    for m in models:
        dists = [Normal(means=f32(m.means_[k]), covs=f32(m.covars_[k]), covariance_type="diag") for k in range(m.n_states)]
        peers.append(DenseHMM(dists, edges=f32(m.transmat_), starts=f32(m.startprob_)))
    Xt = f32(X3)
    with torch.no_grad():
        t = best_of(lambda: [p.log_probability(Xt) for p in peers], max(1, repeat // 2))
    return {f"pomegranate DenseHMM x{len(models)} (float32)": t}


def bench_fit(repeat: int, topology: str) -> None:
    rng = np.random.default_rng(1)
    K, D, N, T, iters = 10, 4, 20, 100, 20
    gen = random_models(1, K, D, rng, topology=topology)[0]
    seqs = [gen.sample(T, torch.Generator().manual_seed(i))[0] for i in range(N)]
    X = np.concatenate([s.numpy() for s in seqs])
    init = random_models(1, K, D, np.random.default_rng(2), topology=topology)[0]

    def ours():
        init.clone().fit(seqs, n_iter=iters, tol=-np.inf, init=False)

    def peer():
        h = init.to_hmmlearn()
        h.set_params(n_iter=iters, tol=-np.inf, init_params="", implementation="scaling")
        h.fit(X, [T] * N)

    a, b = best_of(ours, repeat), best_of(peer, max(1, repeat // 2))
    print(f"(b) one Baum-Welch fit: {K} states ({topology}), {N} sequences of T={T}, {iters} iterations")
    print(f"    cimodel fit {a * 1e3:9.1f} ms   hmmlearn-scaling {b * 1e3:9.1f} ms   ratio {b / a:5.2f} (target >= 1.5)")


def bench_many(repeat: int) -> None:
    rng = np.random.default_rng(3)
    K, D, M, N, T, iters = 10, 2, 50, 5, 80, 10
    gens = random_models(M, K, D, rng)
    groups = [[g.sample(T, torch.Generator().manual_seed(100 * j + i))[0] for i in range(N)] for j, g in enumerate(gens)]

    def batched():
        fit_models([GaussianHMM(K, D) for _ in range(M)], groups, n_iter=iters, tol=-np.inf)

    def separate():
        for g in groups:
            GaussianHMM(K, D).fit(g, n_iter=iters, tol=-np.inf)

    a, b = best_times([batched, separate], repeat)
    print(f"(c) {M} left-right models ({K} states, {N} sequences of T={T} each, {iters} iterations)")
    print(f"    fit_models (one batch) {a * 1e3:7.1f} ms   {M} separate fits {b * 1e3:7.1f} ms   ratio {b / a:5.2f}"
          " (target >= 10; best of the arms run by turns)")


def _criterion_model(K: int, cov: str, seed: int = 10):
    """hmmlearn's test_criterion generator: well-separated means (x10), 3-D, random chain (K states)."""
    from hmmlearn import hmm as hl
    from hmmlearn.tests import make_covar_matrix, normalized

    prng = np.random.RandomState(seed)
    g = hl.GaussianHMM(K, cov, init_params="")
    g.startprob_ = normalized(prng.rand(K))
    g.transmat_ = normalized(prng.rand(K, K), axis=1)
    g.means_ = prng.randint(-20, 20, (K, 3)) * 10
    g.covars_ = make_covar_matrix(cov, K, 3, random_state=prng)
    return g


def bench_long(repeat: int) -> None:
    from hmmlearn import hmm as hl

    print("(d) long sequences, 3-D, ergodic (hmmlearn's test_criterion data); ratios = hmmlearn-scaling / cimodel")
    print(f"    {'cov':<5}{'T':>6}{'K':>4} | {'score ms':>9}{'hl ms':>8}{'ratio':>7} | {'bank10 ms':>10}{'ratio':>7} |"
          f" {'fit ms/it':>10}{'hl ms/it':>9}{'ratio':>7}{'iters':>6}{'hl it':>6}")
    for cov in ("diag", "full"):
        for T in (2000, 10000):
            for K in (2, 4, 10):
                gen = _criterion_model(K, cov)
                X, _ = gen.sample(T, random_state=np.random.RandomState(42))
                x = torch.tensor(X)
                h = gen.__class__(K, cov, init_params="", implementation="scaling")
                h.startprob_, h.transmat_, h.means_, h.covars_ = gen.startprob_, gen.transmat_, gen.means_, gen._covars_
                ours = GaussianHMM.from_hmmlearn(h, topology="ergodic")
                bank = HMMBank([ours.clone() for _ in range(10)])
                t_ours = best_of(lambda: ours.score(x), repeat)
                t_hl = best_of(lambda: h.score(X), repeat)
                with torch.no_grad():
                    t_bank = best_of(lambda: bank.log_likelihood([x]), max(1, repeat // 2))
                # Baum-Welch from the same start (hmmlearn's own initialisation, fixed seed), hmmlearn's priors
                fit_data = _criterion_model(3, cov).sample(T, random_state=np.random.RandomState(42))[0]
                init = hl.GaussianHMM(K, cov, random_state=np.random.RandomState(1))
                init._init(fit_data, [T])
                init._check()

                def peer_start(init=init, K=K, cov=cov):
                    ref = hl.GaussianHMM(K, cov, init_params="", n_iter=500, tol=1e-2, implementation="scaling")
                    ref.startprob_, ref.transmat_, ref.means_, ref.covars_ = (init.startprob_, init.transmat_,
                                                                              init.means_, init._covars_)
                    return ref

                def peer_fit(ref, fit_data=fit_data):
                    with np.errstate(all="ignore"):
                        ref.fit(fit_data)

                x_fit = torch.tensor(fit_data)
                t_hl_fit, ref = best_fit(peer_start, peer_fit, repeat)
                hl_ok = np.isfinite(ref.monitor_.history[-1])
                t_fit, mine = best_fit(lambda: GaussianHMM.from_hmmlearn(peer_start(), topology="ergodic", min_covar=1e-9),
                                       lambda m: m.fit(x_fit, init=False), repeat)
                it, hl_it = mine.monitor_.iter, ref.monitor_.iter
                per, hl_per = t_fit / max(1, it), t_hl_fit / max(1, hl_it)
                print(f"    {cov:<5}{T:>6}{K:>4} | {t_ours * 1e3:9.2f}{t_hl * 1e3:8.2f}{t_hl / t_ours:7.1f} | "
                      f"{t_bank * 1e3:10.2f}{10 * t_hl / t_bank:7.1f} | {per * 1e3:10.2f}{hl_per * 1e3:9.2f}"
                      f"{hl_per / per:7.2f}{it:6d}{hl_it:6d}{'' if hl_ok else '  (hmmlearn: NaN)'}", flush=True)


def _rss_kib(field: str) -> int:
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise OSError(field)


def cpu_peak_start() -> int | None:
    """Resets this process's peak resident memory (Linux: ``/proc/self/clear_refs``); returns the resident KiB now."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _rss_kib("VmRSS")
    except OSError:
        return None


def cpu_peak_mib(start: int | None) -> float:
    """Peak resident memory above ``start`` (cpu_peak_start) in MiB; NaN where the kernel cannot say. A lower bound
    of what the work allocated: memory the allocator kept from earlier work is reused without growing."""
    try:
        return float("nan") if start is None else (_rss_kib("VmHWM") - start) / 1024
    except OSError:
        return float("nan")


def bench_device(repeat: int, device: str) -> None:
    """Scoring N=1e4 x M=1e3 (T=100, K=10) and a batched fit of 1e3 models on ``device`` vs a tenth on the CPU."""
    rng = np.random.default_rng(7)
    K, D, T, M, N = 10, 4, 100, 1000, 10_000
    if not torch.cuda.is_available() and device.startswith("cuda"):
        print(f"({device}) no CUDA device here: skipped (the figures in benchmarks/README.md say where they came from)")
        return
    models = random_models(M, K, D, rng, topology="left-right")
    seqs = torch.tensor(rng.normal(size=(N, T, D)))
    for dev, m_, n_ in ((device, M, N), ("cpu", M // 10, N // 10)):
        bank = HMMBank([m.clone().to(dev) for m in models[:m_]])
        xs = seqs[:n_].to(dev)
        cuda = dev.startswith("cuda")
        if cuda:
            torch.cuda.reset_peak_memory_stats()
            torch.cuda.synchronize()
        start = None if cuda else cpu_peak_start()
        with torch.no_grad():
            t = best_of(lambda: (bank.log_likelihood(xs), torch.cuda.synchronize() if cuda else None),
                        max(1, repeat // 2))
        peak = torch.cuda.max_memory_allocated() / 2**20 if cuda else cpu_peak_mib(start)
        print(f"    ({dev}) score {n_} x {m_} (T={T}, K={K}): {t:8.2f} s  {n_ * m_ * T / t:.3g} pair-frames/s"
              f"  peak {'GPU memory' if cuda else 'resident memory above the start'} {peak:.0f} MiB")
        groups = [[s] for s in seqs[:m_].to(dev).unbind(0)]
        fresh = [GaussianHMM(K, D, device=dev) for _ in range(m_)]
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        start = None if cuda else cpu_peak_start()
        t0 = time.perf_counter()
        fit_models(fresh, groups, n_iter=10, tol=-np.inf)
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter() - t0
        peak = torch.cuda.max_memory_allocated() / 2**20 if cuda else cpu_peak_mib(start)
        print(f"    ({dev}) fit {m_} models (1 sequence of T={T} each, 10 iterations): {t:8.2f} s"
              f"  peak {'GPU memory' if cuda else 'resident memory above the start'} {peak:.0f} MiB")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--only", default="a,b,c,d", help="comma-separated parts to run (a, b, c, d)")
    p.add_argument("--device", default=None, help="also run the GPU benchmark on this device, e.g. cuda")
    args = p.parse_args()
    parts = set(args.only.split(","))
    print(f"machine: {cpu_name()}, {torch.get_num_threads()} torch thread(s), torch {torch.__version__}, "
          f"compiled kernels: {kernels.available()}")
    if "a" in parts:
        bench_scoring(args.repeat, "left-right")
        bench_scoring(args.repeat, "ergodic")
    if "b" in parts:
        bench_fit(args.repeat, "ergodic")
        bench_fit(args.repeat, "left-right")
    if "c" in parts:
        bench_many(args.repeat)
    if "d" in parts:
        bench_long(args.repeat)
    if args.device:
        bench_device(args.repeat, args.device)


if __name__ == "__main__":
    main()
