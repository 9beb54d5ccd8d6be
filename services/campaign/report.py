"""The plots of a finished campaign, drawn from its ``results.parquet``.

- ``distributions.png``: the estimation error (RMSE, m), the fleet's energy (Wh) and distance
  travelled (m) over the successful runs: box plots per value of the campaign's first varied
  parameter other than the seed, or histograms when only the seed varies.
- ``pareto.png``: energy against estimation error and against the final centroid error, every
  run a dot coloured by its α, the median of each α setting marked (of each of 10 α bins when α
  was drawn at random), and the Pareto front
  (no other setting is better in both) drawn through those medians.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mpc_track.services.campaign.store import ResultStore

DISTRIBUTIONS = (("estimation_error_m.rmse", "estimation error RMSE (m)"),
                 ("energy_wh.total", "fleet energy (Wh)"),
                 ("distance_m.total", "fleet distance travelled (m)"))
MAX_ALPHA_SETTINGS = 10
PARETO_AXES = (("estimation_error_m.rmse", "estimation error RMSE (m)"),
               ("formation.final_centroid_error_m", "final centroid error (m)"))


def pareto_front(x, y) -> np.ndarray:
    """Indices of the points (x_i, y_i) that no other point dominates (≤ in both, < in one),
    both to be minimised, sorted by x. NaN points are never on the front."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    finite = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    order = finite[np.lexsort((y[finite], x[finite]))]  # by x, ties by y
    front, best_y = [], np.inf
    for i in order:
        if y[i] < best_y:  # strictly better in y than everything at smaller or equal x
            front.append(i)
            best_y = y[i]
    return np.array(front, dtype=int)


def varied_parameters(frame, description: dict) -> list[str]:
    """The parameters the campaign ``description`` varies (grid, then sample; not the seed) that
    take more than one value among the rows of ``frame``."""
    sample = description.get("sample", {})
    keys = [*description.get("grid", {}), *sample.get("uniform", {}), *sample.get("choice", {})]
    return [k for k in keys if k != "seed" and k in frame and frame[k].nunique(dropna=True) > 1]


def _alpha_column(frame, varied: list[str]) -> str:
    """The α that varies most directly: a varied alpha/alpha_K parameter, else the fleet mean."""
    for column in varied:
        if column == "alpha" or column.startswith("alpha_"):
            return column
    alphas = [c for c in frame.columns if c.startswith("scenario.alpha.")]
    frame["alpha (fleet mean)"] = frame[alphas].mean(axis=1)
    return "alpha (fleet mean)"


def plot_distributions(frame, varied: list[str], path: Path) -> Path:
    import matplotlib.pyplot as plt

    group = varied[0] if varied else None
    fig, axes = plt.subplots(1, len(DISTRIBUTIONS), figsize=(5 * len(DISTRIBUTIONS), 4), squeeze=False)
    for ax, (column, label) in zip(axes[0], DISTRIBUTIONS):
        if group is None:
            ax.hist(frame[column].dropna().to_numpy(float), bins="auto")
            ax.set_xlabel(label)
            ax.set_ylabel("runs")
            continue
        # one box per setting (median, quartiles, 1.5 IQR whiskers), the runs as dots over it
        parts = [(value, part[column].dropna().to_numpy(float)) for value, part in frame.groupby(group, sort=True)]
        ax.boxplot([values for _, values in parts], widths=0.5, showfliers=False)
        for k, (_, values) in enumerate(parts, start=1):
            ax.plot(np.full(values.size, k) + np.linspace(-0.12, 0.12, values.size), values, ".", alpha=0.5)
        ax.set_xticks(range(1, len(parts) + 1), [f"{value:g}" if isinstance(value, float) else str(value)
                                                 for value, _ in parts])
        ax.set_xlabel(group)
        ax.set_ylabel(label)
    fig.suptitle(f"{len(frame)} runs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_pareto(frame, varied: list[str], path: Path) -> Path:
    import matplotlib.pyplot as plt
    import pandas as pd

    alpha = _alpha_column(frame, varied)
    energy = "energy_wh.total"
    setting = frame[alpha]
    if setting.nunique() > MAX_ALPHA_SETTINGS:  # a random sample: α in bins, each at its bin's middle
        setting = pd.cut(setting, MAX_ALPHA_SETTINGS).map(lambda interval: interval.mid).astype(float)
    medians = frame.groupby(setting)[[energy] + [c for c, _ in PARETO_AXES]].median()
    # one colour scale for the runs and the medians, so a median has its runs' colour
    norm = plt.Normalize(frame[alpha].min(), frame[alpha].max())
    fig, axes = plt.subplots(1, len(PARETO_AXES), figsize=(6 * len(PARETO_AXES), 4.5), squeeze=False)
    for ax, (column, label) in zip(axes[0], PARETO_AXES):
        dots = ax.scatter(frame[column], frame[energy], c=frame[alpha], s=12, alpha=0.5, cmap="viridis", norm=norm)
        ax.scatter(medians[column], medians[energy], c=medians.index.to_numpy(float), cmap="viridis", norm=norm,
                   s=70, edgecolors="k", label=f"median per {alpha}")
        front = pareto_front(medians[column], medians[energy])
        ax.plot(medians[column].to_numpy()[front], medians[energy].to_numpy()[front], "k--", label="Pareto front")
        for a, x, y in zip(medians.index, medians[column], medians[energy]):
            ax.annotate(f"{a:g}", (x, y), textcoords="offset points", xytext=(4, 4), fontsize="small")
        ax.set_xlabel(label)
        ax.set_ylabel("fleet energy (Wh)")
        ax.legend(fontsize="small")
        fig.colorbar(dots, ax=ax, label=alpha)
    fig.suptitle("energy against tracking quality over α (lower left is better)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(out_dir) -> tuple[list[Path], str]:
    """Draw the campaign's plots into ``out_dir``; returns their paths and a one-line summary."""
    store = ResultStore(out_dir)
    table = store.read_table()
    ok = table[table["status"] == "ok"].copy()
    failed = len(table) - len(ok)
    if ok.empty:
        return [], f"{len(table)} runs, none succeeded ({failed} failed): nothing to plot"
    varied = varied_parameters(ok, store.description())
    paths = [plot_distributions(ok, varied, store.out_dir / "distributions.png"),
             plot_pareto(ok, varied, store.out_dir / "pareto.png")]
    err, energy = ok["estimation_error_m.rmse"], ok["energy_wh.total"]
    text = (f"{len(table)} runs, {len(ok)} ok, {failed} failed; estimation error RMSE median "
            f"{err.median():.2f} m (5-95 %: {err.quantile(0.05):.2f}-{err.quantile(0.95):.2f} m); "
            f"fleet energy median {energy.median():.1f} Wh")
    return paths, text
