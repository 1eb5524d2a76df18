"""HMM engine benchmark: cimodel against hmmlearn (and pomegranate if installed), measured in the same run.

    python benchmarks/hmm_bench.py [--repeat 5]

torch is pinned to ONE thread (small HMM workloads swing up to 10x with 2 threads on 2-core
machines). Prints seconds and ratios (peer time / cimodel time; > 1 means cimodel is faster):
(a) score 200 sequences (T=100, D=4) against 50 diag 10-state HMMs: ``HMMBank.log_likelihood``
    versus hmmlearn's per-model ``score(X, lengths)`` with implementation="log" and "scaling";
    target >= 20x over hmmlearn-scaling;
(b) one Baum-Welch fit, 10 states, 20 sequences, 20 iterations, from the same initial parameters (ergodic,
    hmmlearn's default, and left-right, ours; hmmlearn keeps the zeros of a left-right transmat): target no
    slower than hmmlearn-scaling;
(c) 50 models fitted at once (``fit_models``) versus 50 separate ``fit`` calls.
"""

from __future__ import annotations

import argparse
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

from cimodel.hmm import GaussianHMM, HMMBank, fit_models  # noqa: E402


def best_of(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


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
    print(f"    -> cimodel float64 is {res['hmmlearn score() x50 (scaling)'] / base:.1f}x faster than hmmlearn-scaling (target >= 20x)")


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
    print(f"    cimodel fit {a * 1e3:9.1f} ms   hmmlearn-scaling {b * 1e3:9.1f} ms   ratio {b / a:5.2f} (target >= 1)")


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

    a, b = best_of(batched, max(1, repeat // 2)), best_of(separate, max(1, repeat // 2))
    print(f"(c) {M} left-right models ({K} states, {N} sequences of T={T} each, {iters} iterations)")
    print(f"    fit_models (one batch) {a:7.2f} s   {M} separate fits {b:7.2f} s   ratio {b / a:5.2f}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args()
    print(f"machine: {cpu_name()}, {torch.get_num_threads()} torch thread(s), torch {torch.__version__}")
    bench_scoring(args.repeat, "left-right")
    bench_scoring(args.repeat, "ergodic")
    bench_fit(args.repeat, "ergodic")
    bench_fit(args.repeat, "left-right")
    bench_many(args.repeat)


if __name__ == "__main__":
    main()
