"""Benchmark of the OT toolkit (sprlcli.ot): Monge-map latency and barycenter scaling.

Run: python benchmarks/ot_toolkit.py [--sizes 1000 10000] [--threads 2] [--quick]

Rerun it whenever ``sprlcli/ot.py`` changes; its output starts with the commit it measured.
``--threads`` sets torch's and KeOps' thread counts (:func:`sprlcli.ot.set_threads`); set
``OMP_WAIT_POLICY`` in the environment to compare spinning and sleeping OpenMP threads.

1. One Monge map at 500 particles in 2-D (the size WB-SPRL / CURROT use every iteration),
   per backend, median of repeats (target: at most 0.05 s).
2. The barycenter (weights 0.3 / 0.7) of two 2-D sets per size and backend, each case in a
   fresh subprocess so its peak RSS (ru_maxrss, imports included) is its own (target at
   10,000 particles: at most 15 s and 2 GiB). Both sets have independent coordinates, so
   the exact barycenter is the product of the 1-D quantile averages of the marginals; the
   error reported is the mean absolute quantile error of the barycenter's marginals against
   that 1-D answer, as a fraction of the spread (worst coordinate), which also contains the
   small sampling error of a 2-D empirical measure being only approximately a product.
   A case running past ``--limit`` seconds is stopped and reported as such.
3. ``--largest``: per backend, the sizes of a ladder (1k, 2k, 5k, 10k, 20k, 50k, 100k) in
   turn until one misses the 10,000-particle target (15 s or 2 GiB peak RSS); the last size
   that met it is "the largest size that fits".
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

# This file is named ot.py: drop its folder from the path so `import ot` finds POT.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402

CASE_BACKENDS = ("exact", "sinkhorn/tensorized", "sinkhorn/multiscale")


def make_sets(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = np.column_stack([rng.normal(0.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
    b = np.column_stack([rng.exponential(1.0, n) + 3.0, rng.normal(2.0, 0.5, n)])
    return a, b


def quantile_error(z: np.ndarray, sets: list[np.ndarray], w: np.ndarray) -> float:
    n = len(z)
    q = (np.arange(n) + 0.5) / n
    worst = 0.0
    for j in range(z.shape[1]):
        truth = sum(
            wk * np.quantile(s[:, j], q, method="inverted_cdf")
            for wk, s in zip(w, sets, strict=True)
        )
        err = np.abs(np.sort(z[:, j]) - truth).mean() / (truth.max() - truth.min())
        worst = max(worst, float(err))
    return worst


def run_case(n: int, backend: str, threads: int) -> dict:
    """One barycenter, in this process (called in a child by main)."""
    from sprlcli import ot as sot

    sot.set_threads(threads)  # torch's pool and KeOps' (the system libgomp)

    a, b = make_sets(n)
    w = np.array([0.3, 0.7])
    if backend.startswith("sinkhorn/"):
        # Force GeomLoss' sub-backend through the module thresholds.
        if backend == "sinkhorn/multiscale":
            if not sot.keops_available():
                return {"skipped": "pykeops not installed"}
            sot.TENSORIZED_MAX_PAIRS = sot.MULTISCALE_MIN_PAIRS = 0
        else:
            sot.TENSORIZED_MAX_PAIRS = sot.MULTISCALE_MIN_PAIRS = 10**18
        chosen = "sinkhorn"
    else:
        chosen = "exact"
    # Imports (POT, GeomLoss) and KeOps' kernel compilation (cached on disk) stay outside the
    # timing: a small barycenter first.
    small_a, small_b = make_sets(200, seed=1)
    sot.barycenter([small_a, small_b], w, backend=chosen)
    start, cpu = time.perf_counter(), time.process_time()
    res = sot.barycenter([a, b], w, backend=chosen)
    seconds = time.perf_counter() - start
    return {
        "seconds": seconds,
        "cpu_seconds": time.process_time() - cpu,
        "backend": res.backend,
        "error": quantile_error(res.particles, [a, b], w),
    }


def monge_latency(repeats: int, threads: int) -> list[tuple[str, float]]:
    from sprlcli import ot as sot

    sot.set_threads(threads)

    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(500, 2)), rng.normal(size=(500, 2)) * [1.0, 0.5] + 1.0
    out = []
    for backend in ("exact", "sinkhorn"):
        sot.monge_map(x, y, backend=backend)  # warm-up: imports, allocator
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            sot.monge_map(x, y, backend=backend)
            times.append(time.perf_counter() - t)
        out.append((sot.resolve_backend(500, 500, 2, backend), float(np.median(times))))
    return out


def child_main(n: int, backend: str, threads: int) -> None:
    result = run_case(n, backend, threads)
    result["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(result))


def spawn(n: int, backend: str, threads: int, limit: float) -> dict:
    cmd = [sys.executable, __file__, "--child", str(n), backend, "--threads", str(threads)]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=limit, env=env)
    except subprocess.TimeoutExpired:
        return {"timeout": limit}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        return {"failed": tail[0][:120]}
    return json.loads(lines[-1])


def commit() -> str:
    """The measured checkout (the table records it: rerun when sprlcli/ot.py changes)."""
    try:
        out = subprocess.run(
            ["git", "-C", _HERE, "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--backends", nargs="+", default=list(CASE_BACKENDS))
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--limit", type=float, default=300.0, help="seconds before a case is stopped")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--largest", action="store_true", help="find the largest size that fits")
    ap.add_argument("--fit-seconds", type=float, default=15.0)
    ap.add_argument("--fit-mib", type=float, default=2048.0)
    ap.add_argument("--child", nargs=2, metavar=("N", "BACKEND"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child_main(int(args.child[0]), args.child[1], args.threads)
        return

    print(
        f"commit {commit()}; load average at start: {os.getloadavg()}; torch and KeOps "
        f"threads: {args.threads}; OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}"
    )
    if args.largest:
        largest(args)
        return
    print(f"\n## One Monge map, 500 particles, 2-D (median of {args.repeats})")
    for name, sec in monge_latency(args.repeats, args.threads):
        print(f"  {name:22s} {sec:8.4f} s")

    print("\n## Barycenter of two 2-D sets (w = 0.3, 0.7)")
    print(
        f"  {'n':>7s}  {'backend':22s} {'time s':>9s} {'CPU s':>7s} {'peak RSS MiB':>13s} "
        f"{'err/spread':>11s}"
    )
    for n in args.sizes:
        for backend in args.backends:
            r = spawn(n, backend, args.threads, args.limit)
            if "seconds" in r:
                print(
                    f"  {n:7d}  {r['backend']:22s} {r['seconds']:9.2f} {r['cpu_seconds']:7.2f} "
                    f"{r['peak_rss_mib']:13.0f} {r['error']:11.2e}",
                    flush=True,
                )
            else:
                why = r.get("skipped") or r.get("failed") or f"stopped after {r['timeout']:.0f} s"
                print(f"  {n:7d}  {backend:22s} {why}", flush=True)


def largest(args: argparse.Namespace) -> None:
    ladder = [1000, 2000, 5000, 10000, 20000, 50000, 100000]
    print(f"\n## Largest size within {args.fit_seconds:.0f} s and {args.fit_mib:.0f} MiB")
    for backend in args.backends:
        fits = None
        for n in ladder:
            # A case twice over the time target cannot fit; do not wait for it.
            r = spawn(n, backend, args.threads, 2 * args.fit_seconds)
            if "seconds" not in r:
                why = r.get("skipped") or r.get("failed") or f"stopped after {r['timeout']:.0f} s"
                print(f"  {n:7d}  {backend:22s} {why}", flush=True)
                break
            ok = r["seconds"] <= args.fit_seconds and r["peak_rss_mib"] <= args.fit_mib
            print(
                f"  {n:7d}  {r['backend']:22s} {r['seconds']:9.2f} s {r['peak_rss_mib']:7.0f} MiB "
                f"err {r['error']:.2e} {'fits' if ok else 'over'}",
                flush=True,
            )
            if not ok:
                break
            fits = n
        print(f"  largest that fits for {backend}: {fits}", flush=True)


if __name__ == "__main__":
    main()
