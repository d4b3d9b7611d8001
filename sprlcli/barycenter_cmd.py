"""``sprl barycenter``: the W2 barycenter of particle files, as a command.

A plain typer-compatible function; ``cli.py`` registers it with
``app.command("barycenter")(barycenter)``. Bad input raises :class:`sprlcli.errors.SprlError`
subclasses (the CLI prints one paragraph and exits with their code); nothing is written
unless the whole computation succeeded.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from sprlcli import ot as sot
from sprlcli.atomic import AtomicPath
from sprlcli.cli_types import path
from sprlcli.errors import ConfigError, OutOfMemory, UsageError
from sprlcli.limits import MAX_THREADS
from sprlcli.particles_io import (
    ParticleSet,
    check_output_path,
    check_same_dimension,
    check_writable,
    read_particles,
    write_particles,
)

PLOT_FORMATS = (".png", ".pdf", ".svg")
# More barycenter particles than this would not fit the OT solvers' memory anyway.
MAX_PARTICLES = 10**7

W2_MODES = ("plan", "debiased", "none")


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def split_inputs_and_weights(
    inputs: list[Path], weights: list[float] | None
) -> tuple[list[Path], list[float] | None]:
    """Let ``--weights 0.3 0.7`` work: click hands the second number over as an input path.

    A trailing input that parses as a number and is not an existing file is a weight.
    """
    inputs = list(inputs)
    extra: list[float] = []
    while weights is not None and inputs and _is_float(str(inputs[-1])) and not inputs[-1].exists():
        extra.insert(0, float(str(inputs.pop())))
    return inputs, (None if weights is None else [*weights, *extra])


def check_weights(weights: list[float] | None, k: int) -> np.ndarray:
    """The barycenter weights w_k of the k input files (default 1/k), as ``ot`` checks them."""
    try:
        return sot.barycenter_weights(weights, k)
    except ValueError as exc:
        hint = " (one weight per input file, in order)" if weights and len(weights) != k else ""
        raise ConfigError(f"--weights: {exc}{hint}.") from None


def _moments(x: np.ndarray, masses: np.ndarray | None) -> tuple[list[float], list[float]]:
    m = np.full(len(x), 1.0 / len(x)) if masses is None else masses
    mean = m @ x
    std = np.sqrt(m @ (x - mean) ** 2)
    return mean.tolist(), std.tolist()


def _fmt_vec(v: list[float], shown: int = 4) -> str:
    body = ", ".join(f"{a:.4g}" for a in v[:shown])
    return f"[{body}{', ...' if len(v) > shown else ''}]"


def draw_plot(
    path: Path, sets: list[ParticleSet], bary: np.ndarray, weights: np.ndarray, overwrite: bool
) -> AtomicPath:
    """Inputs and barycenter: 1-D histograms, 2-D scatter, first two dims for d > 2.

    Draws into a temporary file beside ``path`` and returns it uncommitted; the caller commits
    it once everything else succeeded (or discards it), so a failure leaves nothing behind.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = bary.shape[1]
    fig, ax = plt.subplots(figsize=(6, 5))
    labels = [f"{s.path.name} (w={w:.3g})" for s, w in zip(sets, weights, strict=True)]
    if d == 1:
        lo = min(float(s.particles.min()) for s in sets)
        hi = max(float(s.particles.max()) for s in sets)
        bins = np.linspace(lo, hi, 50).tolist()
        for s, lab in zip(sets, labels, strict=True):
            ax.hist(
                s.particles[:, 0], bins=bins, weights=s.weights, density=True, alpha=0.4, label=lab
            )
        ax.hist(
            bary[:, 0],
            bins=bins,
            density=True,
            histtype="step",
            lw=2,
            color="k",
            label="barycenter",
        )
        ax.set_xlabel("x0")
    else:
        for s, lab in zip(sets, labels, strict=True):
            ax.scatter(s.particles[:, 0], s.particles[:, 1], s=4, alpha=0.4, label=lab)
        ax.scatter(bary[:, 0], bary[:, 1], s=4, c="k", label="barycenter")
        ax.set_xlabel("x0")
        ax.set_ylabel("x1")
        if d > 2:
            ax.set_title(f"first two of {d} dimensions")
    ax.legend(fontsize="small")
    fig.tight_layout()
    check_output_path_plot(path, overwrite)
    plot_file = AtomicPath(path)
    try:
        with open(plot_file.tmp, "wb") as fh:
            fig.savefig(fh, format=path.suffix.lower().lstrip("."), dpi=120)
    except BaseException:
        plot_file.discard()
        raise
    finally:
        plt.close(fig)
    return plot_file


def check_output_path_plot(path: Path, overwrite: bool) -> None:
    if path.suffix.lower() not in PLOT_FORMATS:
        raise ConfigError(
            f"Plot file '{path}': unknown extension {path.suffix!r}; use one of "
            f"{', '.join(PLOT_FORMATS)}."
        )
    check_writable(path, "Plot file", overwrite)


def distances(
    res: sot.BarycenterResult,
    sets: list[ParticleSet],
    mode: str,
    backend: str,
    blur: float,
    scaling: float,
) -> list[float | None]:
    """The W2 column: from the barycenter's own transports, debiased Sinkhorn, or none.

    ``plan`` reads W2 off the transports the barycenter already solved (for two inputs the
    geodesic split of their distance, exact with an exact plan; see
    :func:`sprlcli.ot.barycenter_distances`) and solves one plain OT problem for any input
    they do not cover. ``debiased`` computes each from scratch as the debiased Sinkhorn
    divergence (three OT problems each, ~3x the barycenter per input with KeOps).
    """
    if mode == "none":
        return [None] * len(sets)
    known = res.w2 if mode == "plan" and res.w2 is not None else [None] * len(sets)
    out: list[float | None] = []
    for s, dist in zip(sets, known, strict=True):
        if dist is None:
            solve = sot.transport if mode == "plan" else sot.w2
            found = solve(
                res.particles,
                s.particles,
                x_weights=res.weights,
                y_weights=s.weights,
                backend=backend,
                blur=blur,
                scaling=scaling,
            )
            dist = found if isinstance(found, float) else float(np.sqrt(found.cost))
        out.append(dist)
    return out


def _render_table(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="Wasserstein barycenter")
    for col in ("input", "weight", "n", "d", "mean", "std", "W2 to barycenter"):
        table.add_column(col, justify="left" if col in ("input", "mean", "std") else "right")
    for row in report["inputs"]:
        table.add_row(
            row["path"],
            f"{row['weight']:.4g}",
            str(row["n"]),
            str(row["d"]),
            _fmt_vec(row["mean"]),
            _fmt_vec(row["std"]),
            "-" if row["w2"] is None else f"{row['w2']:.5g}",
        )
    b = report["barycenter"]
    table.add_row(
        f"barycenter -> {b['path']}",
        "",
        str(b["n"]),
        str(b["d"]),
        _fmt_vec(b["mean"]),
        _fmt_vec(b["std"]),
        "",
    )
    # Off a terminal (pipes, files) rich would wrap at 80 columns and split the paths.
    console = Console(file=sys.stdout, width=None if sys.stdout.isatty() else 160)
    console.print(table)
    s = report["seconds"]
    console.print(
        f"backend: {report['backend']}  iterations: {report['iterations']}"
        f"{'' if report['converged'] else ' (not converged)'}"
        f"  time: barycenter {s['barycenter']:.3f} s,"
        f" W2 {s['w2']:.3f} s, total {s['total']:.3f} s"
    )
    if report.get("plot"):
        console.print(f"plot: {report['plot']}{report.get('plot_note', '')}")


# The network simplex holds dense n x m float64 costs and plan, and a copy or two of them.
EXACT_BYTES_PER_PAIR = 32


def available_memory() -> int | None:
    """Bytes the kernel says a new allocation can get (Linux ``MemAvailable``); None elsewhere."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_exact_fits(n: int, m: int) -> None:
    """OutOfMemory before computing when ``--backend exact`` on n x m pairs cannot fit: POT's
    solver would otherwise swap the machine for minutes, deaf to SIGTERM inside its C loop."""
    need, have = EXACT_BYTES_PER_PAIR * n * m, available_memory()
    if have is not None and need > have:
        raise OutOfMemory(
            f"--backend exact on {n:,} x {m:,} particle pairs needs about {need / 2**30:.1f} GiB "
            f"for its dense cost and plan matrices; this machine has {have / 2**30:.1f} GiB "
            "available. Use --backend sinkhorn (or auto), or fewer particles (--n)."
        )


def barycenter(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="Two or more particle files (.npy, .npz with 'particles', .csv).", parser=path
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="Output file; format by extension (.npy/.npz/.csv).",
            parser=path,
        ),
    ],
    weights: Annotated[
        list[float] | None,
        typer.Option(
            "--weights",
            "-w",
            help="Barycenter weights w_k, one per input, >= 0, summing to 1 "
            "(--weights 0.3 0.7). Default: equal.",
        ),
    ] = None,
    blur: Annotated[
        float, typer.Option(help="Sinkhorn blur sqrt(eps), in data units.", min=1e-6)
    ] = 0.01,
    scaling: Annotated[
        float, typer.Option(help="Sinkhorn eps-scaling factor in (0, 1).", min=0.01, max=0.999)
    ] = 0.9,
    n: Annotated[
        int | None,
        typer.Option(
            "--n", help="Barycenter particles (default: those of the heaviest input).", min=1
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(min=0, help="Seed for drawing the --n initial particles.")
    ] = 0,
    backend: Annotated[
        str, typer.Option(help="OT backend: auto, sinkhorn (GeomLoss) or exact (POT).")
    ] = "auto",
    plot: Annotated[
        Path | None,
        typer.Option(help="Also draw inputs and barycenter to this .png/.pdf/.svg.", parser=path),
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the report as JSON instead of a table.")
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace existing output files.")] = False,
    w2: Annotated[
        str,
        typer.Option(
            "--w2",
            help="The W2 column: plan (from the barycenter's own transports, no extra cost), "
            "debiased (debiased Sinkhorn, ~3x the barycenter per input) or none.",
        ),
    ] = "plan",
    threads: Annotated[
        int,
        typer.Option(help="CPU threads of torch and KeOps (Sinkhorn).", min=1, max=MAX_THREADS),
    ] = 1,
) -> None:
    """Weighted W2 barycenter of particle sets (e.g. two runs' curriculum snapshots)."""
    t0 = time.perf_counter()
    if w2 not in W2_MODES:
        raise UsageError(f"--w2 must be one of {', '.join(W2_MODES)}, got {w2!r}.")
    if not math.isfinite(blur):  # typer's range check lets inf through
        raise UsageError(f"--blur must be a finite number of data units, got {blur}.")
    inputs, weights = split_inputs_and_weights(inputs, weights)
    if len(inputs) < 2:
        raise UsageError(f"barycenter needs at least two input files, got {len(inputs)}.")
    if backend not in sot.BACKENDS:
        raise UsageError(f"--backend must be one of {', '.join(sot.BACKENDS)}, got {backend!r}.")
    if n is not None and n > MAX_PARTICLES:
        raise ConfigError(
            f"--n {n}: at most {MAX_PARTICLES:,} barycenter particles (the OT solvers hold "
            "n x n costs or n-particle kernels in memory)."
        )
    w = check_weights(weights, len(inputs))
    sets = [read_particles(p) for p in inputs]
    d = check_same_dimension(sets)
    ref = int(np.argmax(w))
    out_has_weights = n is None and sets[ref].weights is not None
    check_output_path(out, overwrite=overwrite, weights=out_has_weights)
    if plot is not None:
        check_output_path_plot(plot, overwrite)
    if backend == "exact":
        check_exact_fits(n or len(sets[ref].particles), max(len(s.particles) for s in sets))

    # Idle OpenMP threads sleep rather than spin (read when torch / KeOps load their
    # runtimes, so before either is imported); see sprlcli.ot.set_threads.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # KeOps prints its notices to stdout; keep stdout for the report (and parseable JSON).
    with contextlib.redirect_stdout(sys.stderr):
        if backend != "exact":
            sot.set_threads(threads)
        tb = time.perf_counter()
        res = sot.barycenter(
            [s.particles for s in sets],
            w.tolist(),
            set_weights=[s.weights for s in sets],
            n=n,
            rng=np.random.default_rng(seed),
            backend=backend,
            blur=blur,
            scaling=scaling,
        )
        t1 = time.perf_counter()
        dists = distances(res, sets, w2, backend, blur, scaling)
        t2 = time.perf_counter()
    finite = all(x is None or math.isfinite(x) for x in dists)
    if not finite or not np.all(np.isfinite(res.particles)):
        raise ConfigError(
            "The barycenter computation produced non-finite values; try --backend exact."
        )

    plot_file = None if plot is None else draw_plot(plot, sets, res.particles, w, overwrite)
    try:
        write_particles(out, res.particles, res.weights, overwrite=overwrite)
    except BaseException:
        if plot_file is not None:
            plot_file.discard()
        raise
    if plot_file is not None:
        plot_file.commit()
    report: dict[str, Any] = {
        "inputs": [],
        "barycenter": {"path": str(out), "n": len(res.particles), "d": d},
        "backend": res.backend,
        "iterations": res.iterations,
        "converged": res.converged,
        "blur": blur,
        "scaling": scaling,
        "w2": w2,
        "threads": threads,
    }
    for s, wk, dist in zip(sets, w, dists, strict=True):
        mean, std = _moments(s.particles, s.weights)
        report["inputs"].append(
            {
                "path": str(s.path),
                "weight": float(wk),
                "n": s.n,
                "d": s.dim,
                "mean": mean,
                "std": std,
                "w2": dist,
            }
        )
    report["barycenter"]["mean"], report["barycenter"]["std"] = _moments(res.particles, res.weights)
    if plot is not None:
        report["plot"] = str(plot)
        if d > 2:
            report["plot_note"] = f" (first two of {d} dimensions)"
    report["seconds"] = {"barycenter": t1 - tb, "w2": t2 - t1, "total": time.perf_counter() - t0}
    if json_out:
        from sprlcli.output import emit

        emit(json.dumps(report, indent=2))
    else:
        _render_table(report)
