"""The figures of an experiment, drawn as a paper would print them.

Two kinds, each written as PNG and PDF into ``plots/``:

* ``curves_<target>``: the learning curves (the paper's Figures 2, 3 and 8), one panel per
  metric, mean ± standard error over seeds per curriculum;
* ``contexts_<target>_<curriculum>``: the curriculum's context distribution p_k at five
  iterations spread over the run (Figures 4, 5 and 7), with the target mu drawn beside it.

A curriculum keeps one colour and its display name (the plugin's ``display_name``, e.g.
"WB-SPRL") in every figure of every experiment, so figures of different experiments can be
set side by side.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sprlcli.atomic import AtomicPath
from sprlcli.runs import RunDir

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

    from sprlcli.experiment import Experiment, RunRecord

# Colour-blind-safe (Okabe-Ito and Tol) colours, one per bundled curriculum. The self-paced
# family gets the strong ones; the baselines the muted ones, and dashed lines (DASHED), so that
# eleven curves stay apart where two colours are close (NP-SPRL's green and PLR's teal).
PALETTE = {
    "wb_sprl": "#D55E00",
    "g_sprl": "#0072B2",
    "np_sprl": "#009E73",
    "currot": "#CC79A7",
    "default": "#000000",
    "random": "#999999",
    "alp_gmm": "#E69F00",
    "goal_gan": "#56B4E9",
    "acl": "#999933",
    "plr": "#44AA99",
    "vds": "#AA4499",
}
DASHED = frozenset({"alp_gmm", "goal_gan", "acl", "plr", "vds"})
# Further curricula (third-party plugins) get a colour from their name, so it is stable too.
_EXTRA = ("#332288", "#117733", "#882255", "#DDCC77", "#661100", "#6699CC", "#AA4466", "#4477AA")

METRIC_LABELS = {
    "discounted_return": "discounted return",
    "return": "return",
    "success_rate": "success rate",
    "length": "episode length",
    "success_length": "steps to success",
    "mastered": "share of test tasks mastered",
}
# Metrics that are shares of episodes or tasks: their axis runs from 0 to 1.
UNIT_INTERVAL = ("success_rate", "mastered")
FONT: dict[RcKeyType, Any] = {
    "font.size": 11,
    "axes.titlesize": 11,
    "axes.labelsize": 11,
    "legend.fontsize": 10,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "figure.titlesize": 12,
}


# --------------------------------------------------------------------------- names and colours


def curriculum_label(name: str) -> str:
    """The curriculum's display name, or its entry-point name when the plugin cannot load."""
    from sprlcli import registry

    try:
        cls = registry.load("curricula", name)
    except Exception:  # a report must draw without the plugin installed
        return name
    return getattr(cls, "display_name", "") or name


def curriculum_color(name: str) -> str:
    if name in PALETTE:
        return PALETTE[name]
    digest = int(hashlib.sha256(name.encode()).hexdigest(), 16)
    return _EXTRA[digest % len(_EXTRA)]


def metric_label(metric: str, target_names: tuple[str, ...] = ()) -> str:
    """Words for a metrics.csv column: ``eval_success_rate`` -> 'success rate on the target'."""
    base, where = metric, ""
    if metric.startswith("eval_"):
        base, where = metric[len("eval_") :], " on the target"
        for t in target_names:  # eval_<extra target>_<metric>
            if base.startswith(f"{t}_"):
                base, where = base[len(t) + 1 :], f" on {t.replace('_', ' ')} contexts"
                break
    elif metric.startswith("train_"):
        base, where = metric[len("train_") :], " in training"
    words = METRIC_LABELS.get(base, base.replace("_", " "))
    return words + where


def is_unit_interval(metric: str) -> bool:
    return any(metric.endswith(m) for m in UNIT_INTERVAL)


@contextmanager
def _style() -> Iterator[Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.rc_context(FONT):
        yield plt


def _save(plt: Any, fig: Any, stem: Path) -> list[Path]:
    paths = []
    for suffix, dpi in ((".png", 120), (".pdf", 150)):  # the PDF's dpi: its rasterized scatters
        path = stem.with_suffix(suffix)
        # The suffix: matplotlib picks the format by the file name's extension.
        with AtomicPath(path, suffix=suffix) as tmp:
            fig.savefig(tmp, dpi=dpi)
        paths.append(path)
    plt.close(fig)
    return paths


# --------------------------------------------------------------------------- learning curves


def curve(runs: list[RunRecord], metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(env steps, mean, s.e., seeds) of ``metric`` at every evaluated iteration."""
    from sprlcli.claims import mean_sem

    by_it: dict[int, list[tuple[float, float]]] = {}
    for r in runs:
        for row in r.rows:
            raw = row.get(metric, "")
            if raw in ("", None):
                continue
            v = float(raw)
            if math.isfinite(v):
                by_it.setdefault(int(row["iteration"]), []).append((float(row["env_steps"]), v))
    its = sorted(by_it)
    steps = np.array([np.mean([s for s, _ in by_it[i]]) for i in its])
    stats = [mean_sem([v for _, v in by_it[i]]) for i in its]
    mean = np.array([m for m, _ in stats])
    sem = np.nan_to_num(np.array([s for _, s in stats]))
    seeds = max((len(by_it[i]) for i in its), default=0)
    return steps, mean, sem, seeds


def plot_curves(exp: Experiment, out_dir: Path) -> list[Path]:
    """Learning curves per target: mean ± s.e. over seeds per curriculum, PNG and PDF."""
    ev = exp.spec.evaluation
    metrics = [ev.metric, *ev.extra_metrics]
    target_names = tuple(t.name for t in exp.spec.targets) + _extra_target_names(exp)
    written: list[Path] = []
    with _style() as plt:
        for t in dict.fromkeys(r.target for r in exp.runs):
            curricula = list(dict.fromkeys(r.curriculum for r in exp.runs if r.target == t))
            fig, axes = plt.subplots(
                1, len(metrics), figsize=(5.2 * len(metrics), 4.0), squeeze=False
            )
            seeds_seen: set[int] = set()
            for ax, m in zip(axes[0], metrics, strict=True):
                for c in curricula:
                    runs = [r for r in exp.runs if r.target == t and r.curriculum == c]
                    steps, mean, sem, seeds = curve(runs, m)
                    if len(steps) == 0:
                        continue
                    seeds_seen.add(seeds)
                    color = curriculum_color(c)
                    ax.plot(
                        steps,
                        mean,
                        color=color,
                        marker="o" if len(steps) < 4 else None,
                        label=curriculum_label(c),
                        lw=1.6,
                        ls="--" if c in DASHED else "-",
                    )
                    ax.fill_between(steps, mean - sem, mean + sem, color=color, alpha=0.2, lw=0)
                ax.set_xlabel("environment steps")
                ax.set_ylabel(metric_label(m, target_names))
                if is_unit_interval(m):
                    ax.set_ylim(-0.02, 1.02)
                ax.grid(alpha=0.3)
                ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            handles, labels = axes[0][0].get_legend_handles_labels()
            if handles:
                axes[0][0].legend(handles, labels, loc="best", frameon=False)
            fig.suptitle(f"{_title(exp, t)} — shaded: mean ± s.e. over {_seeds_text(seeds_seen)}")
            fig.tight_layout()
            written += _save(plt, fig, out_dir / f"curves_{t}")
    return written


def _seeds_text(seen: set[int]) -> str:
    if not seen:
        return "0 seeds"
    lo, hi = min(seen), max(seen)
    n = f"{hi}" if lo == hi else f"{lo} to {hi}"
    return f"{n} seed{'s' if hi != 1 else ''}"


def _title(exp: Experiment, target: str) -> str:
    return f"{exp.spec.name.replace('_', '-')}, target {target.replace('_', ' ')}"


def _extra_target_names(exp: Experiment) -> tuple[str, ...]:
    env = _env_for(exp, None)
    if env is None:
        return ()
    try:
        return tuple(env.evaluation().extra_targets)
    except Exception:
        return ()


# --------------------------------------------------------------------------- context plots


def pick_iterations(available: list[int], k: int = 5) -> list[int]:
    """``k`` iterations spread evenly over ``available`` (first and last included)."""
    if len(available) <= k:
        return list(available)
    idx = np.unique(np.round(np.linspace(0, len(available) - 1, k)).astype(int))
    return [available[i] for i in idx]


def _env_for(exp: Experiment, target: str | None) -> Any:
    """The env plugin of ``target`` (its variant's params), or None when it cannot load."""
    from sprlcli import registry
    from sprlcli.config import deep_merge

    try:
        cls = registry.load("envs", exp.spec.env.name)
        params = dict(exp.spec.env.params)
        if target is not None:
            params = deep_merge(params, exp.spec.target(target).env_params)
        return cls.from_params(params)
    except Exception:  # a report must still draw without the plugin
        return None


def target_points(exp: Experiment, target: str, n: int = 400) -> np.ndarray | None:
    """Samples of the target mu (unique points for atoms), or None when unavailable."""
    env = _env_for(exp, target)
    if env is None:
        return None
    try:
        tspec = exp.spec.target(target)
        dist = env.targets()[tspec.target or tspec.name]
        x = np.asarray(dist.sample(n, np.random.default_rng(0)), dtype=float).reshape(n, -1)
    except Exception:
        return None
    uniq = np.unique(np.round(x, 9), axis=0)
    return uniq if len(uniq) <= 20 else x


def context_curricula(exp: Experiment) -> list[str]:
    """The curricula the spec asks context plots of (``plots.contexts``), else all of them."""
    chosen = exp.spec.plots.contexts
    present = list(dict.fromkeys(r.curriculum for r in exp.runs))
    return [c for c in chosen if c in present] if chosen is not None else present


def plot_contexts(exp: Experiment, out_dir: Path, k: int = 5) -> list[Path]:
    """p_k of the lowest seed at ``k`` iterations, with the target mu; PNG and PDF.

    2-D contexts: a scatter (marker area by particle weight: NP-SPRL's cells); 1-D: a weighted
    histogram. mu is drawn in grey: its samples, or crosses at its atoms.
    """
    env = _env_for(exp, None)
    names = tuple(env.context_space.names) if env is not None else ()
    written: list[Path] = []
    with _style() as plt:
        for t in dict.fromkeys(r.target for r in exp.runs):
            mu = target_points(exp, t)
            for c in context_curricula(exp):
                runs = sorted(
                    (r for r in exp.runs if r.target == t and r.curriculum == c),
                    key=lambda r: r.seed,
                )
                runs = [r for r in runs if RunDir(r.path).snapshots()]
                if not runs:
                    continue
                run = runs[0]
                data = _load_snapshots(run.path, k)
                fig = _context_figure(plt, data, mu, names, env, curriculum_color(c))
                fig.suptitle(
                    f"{_title(exp, t)}: {curriculum_label(c)} context distribution "
                    f"(seed {run.seed}); grey: target μ"
                )
                fig.tight_layout()
                written += _save(plt, fig, out_dir / f"contexts_{t}_{c}")
    return written


def _load_snapshots(run_path: Path, k: int) -> list[tuple[int, np.ndarray, np.ndarray | None]]:
    from sprlcli.particles_io import read_particles

    snaps = dict(RunDir(run_path).snapshots())
    data = []
    for it in pick_iterations(sorted(snaps), k):
        ps = read_particles(snaps[it])
        data.append((it, ps.particles.reshape(len(ps.particles), -1), ps.weights))
    return data


def _bounds(
    data: list[tuple[int, np.ndarray, np.ndarray | None]], env: Any
) -> tuple[np.ndarray, np.ndarray]:
    if env is not None:  # the whole context box, so the panels of every run compare
        space = env.context_space
        lo, hi = np.asarray(space.low, dtype=float), np.asarray(space.high, dtype=float)
    else:
        allp = np.concatenate([d[1] for d in data])
        lo, hi = allp.min(0), allp.max(0)
    # A margin, so contexts on the border (point-mass's narrowest gates) stay visible.
    pad = np.maximum(0.03 * (hi - lo), 1e-3)
    return lo - pad, hi + pad


def _is_concentrated(mu: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """A target of atoms or narrow modes: draw it as crosses, not as a cloud."""
    if len(mu) <= 20:
        return True
    # Narrow modes: every sample lies within 2 % of the box of one of a few points.
    centers = mu[:: max(1, len(mu) // 20)][:20]
    scale = hi[: mu.shape[1]] - lo[: mu.shape[1]]
    d = np.abs(mu[:, None, :] - centers[None, :, :]) / scale
    return bool(np.all(d.max(-1).min(-1) < 0.02))


# A scatter of more points than this is drawn as an image inside the PDF (axes, labels and
# text stay vectors): NP-SPRL's 2,500 weighted grid cells in five panels made a 1.6 MB PDF.
RASTERIZE_ABOVE = 1000


def _context_figure(
    plt: Any,
    data: list[tuple[int, np.ndarray, np.ndarray | None]],
    mu: np.ndarray | None,
    names: tuple[str, ...],
    env: Any,
    color: str,
) -> Any:
    lo, hi = _bounds(data, env)
    fig, axes = plt.subplots(1, len(data), figsize=(3.3 * len(data), 3.6), squeeze=False)
    for ax, (it, p, w) in zip(axes[0], data, strict=True):
        if p.shape[1] >= 2:
            if mu is not None and mu.shape[1] >= 2:
                narrow = _is_concentrated(mu, lo, hi)
                ax.scatter(
                    mu[:, 0],
                    mu[:, 1],
                    s=110 if narrow else 5,
                    marker="x" if narrow else "o",
                    color="0.35" if narrow else "0.6",
                    alpha=0.9 if narrow else 0.3,
                    lw=2 if narrow else None,
                    zorder=1,
                    rasterized=len(mu) > RASTERIZE_ABOVE,
                )
            if w is not None and w.max() > 0:
                keep = w > 1e-3 * w.max()
                ax.scatter(
                    p[keep, 0],
                    p[keep, 1],
                    s=2 + 60 * w[keep] / w.max(),
                    c=color,
                    alpha=0.5,
                    zorder=2,
                    rasterized=int(keep.sum()) > RASTERIZE_ABOVE,
                )
            else:
                ax.scatter(
                    p[:, 0],
                    p[:, 1],
                    s=5,
                    c=color,
                    alpha=0.5,
                    zorder=2,
                    rasterized=len(p) > RASTERIZE_ABOVE,
                )
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            if len(names) >= 2:
                ax.set_xlabel(names[0].replace("_", " "))
                ax.set_ylabel(names[1].replace("_", " "))
        else:
            rng = (float(lo[0]), float(hi[0]))
            ax.hist(p[:, 0], bins=30, range=rng, weights=w, density=True, color=color, alpha=0.8)
            if mu is not None:
                ax.hist(mu[:, 0], bins=30, range=rng, density=True, histtype="step", color="0.4")
            ax.set_xlim(*rng)
            if names:
                ax.set_xlabel(names[0].replace("_", " "))
            ax.set_ylabel("density")
        ax.set_title(f"iteration {it}")
    return fig
