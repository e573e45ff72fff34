"""Figures of the report (matplotlib, Agg, PNG).

* :func:`rms_per_experiment` — like the paper's Figures 3 (VCV) and 4 (words): the mean RMS of
  every experiment, one series per speaker and speed, error bars ± 1 standard deviation;
* :func:`curves_of_take` — like Figure 5: the recorded curve of one take and the synthetic
  curves of a few experiments, with the labelled instants.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: The paper's colours: female 100 red, female 200 yellow, male 100 blue, male 200 green.
SERIES_COLOURS = {
    ("female", 100.0): "tab:red",
    ("female", 200.0): "gold",
    ("male", 100.0): "tab:blue",
    ("male", 200.0): "tab:green",
}
DPI = 100


def rms_per_experiment(
    series: list[tuple[str, float, list]], path: Path, title: str, pc: int = 1
) -> Path:
    """``series``: (speaker, speed, groups) with groups the :class:`~.stats.GroupSummary` list
    of one set. Writes ``path`` (PNG) and returns it."""
    fig, ax = plt.subplots(figsize=(10, 4.2))
    n = max(len(series), 1)
    width = 0.8 / n
    for k, (speaker, speed, groups) in enumerate(series):
        x = np.array([g.experiment for g in groups], float) + (k - (n - 1) / 2) * width
        ax.bar(
            x,
            [g.mean for g in groups],
            width,
            yerr=[g.sd for g in groups],
            capsize=2,
            color=SERIES_COLOURS.get((speaker, float(speed)), f"C{k}"),
            label=f"{speaker} {speed:g} spm",
            error_kw={"elinewidth": 0.8},
        )
    exps = sorted({g.experiment for _s, _v, gs in series for g in gs})
    ax.set_xticks(exps)
    ax.set_xlabel("experiment (Table 4)")
    ax.set_ylabel(f"RMS, PC{pc} (mean ± 1 sd)")
    ax.set_title(title)
    ax.legend(fontsize=8, ncol=4)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def curves_of_take(
    times: np.ndarray,
    recorded: np.ndarray,
    synthetic: dict[int, np.ndarray],
    instants: np.ndarray,
    visemes,
    path: Path,
    title: str,
    pc: int = 1,
) -> Path:
    """Recorded vs synthetic curves of one take (one panel per experiment, like Figure 5)."""
    n = max(len(synthetic), 1)
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.9 * n + 0.6), sharex=True, squeeze=False)
    for ax, (number, curve) in zip(axes[:, 0], synthetic.items()):
        ax.plot(times, recorded, color="black", lw=1.6, label="recorded")
        ax.plot(times, curve, color="tab:orange", lw=1.4, label=f"experiment {number}")
        for t, v in zip(instants, visemes):
            ax.axvline(t, color="grey", ls=":", lw=0.8)
            ax.text(
                t, 1.0, v, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7
            )
        rms = float(np.sqrt(np.mean((curve - recorded) ** 2)))
        ax.set_ylabel(f"PC{pc}")
        ax.legend(loc="upper right", fontsize=7, title=f"RMS {rms:.3f}", title_fontsize=7)
    axes[-1, 0].set_xlabel("time from the take's start (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
