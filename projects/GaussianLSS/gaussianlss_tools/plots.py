"""Line plots of the analysis tools as PNG files (matplotlib, non-interactive Agg backend)."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

__all__ = ['line_plot']


def line_plot(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], path: str | Path,
              xlabel: str, ylabel: str, title: str = '',
              secondary: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
              secondary_label: str = '', xticks: Sequence[float] | None = None,
              annotate: bool = True, dpi: int = 110) -> Path:
    """Plot labelled (x, y) series with markers into a PNG.

    Args:
        series: label -> (xs, ys) on the left axis.
        path: output PNG file (its folder is created).
        xlabel, ylabel, title: axis labels and title.
        secondary: label -> (xs, ys) on a right axis (dashed), e.g. counts beside fractions.
        secondary_label: the right axis label.
        xticks: explicit x tick positions (e.g. the swept k values).
        annotate: write each left-axis value beside its marker.
        dpi: resolution.

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use('Agg', force=False)
    import matplotlib.pyplot as plt

    if not series:
        raise ValueError('line_plot needs at least one series')
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, (xs, ys) in series.items():
        if len(xs) != len(ys):
            raise ValueError(f'series {label!r}: {len(xs)} x values but {len(ys)} y values')
        ax.plot(xs, ys, marker='o', label=label)
        if annotate:
            for x, y in zip(xs, ys):
                ax.annotate(f'{y:.3g}', (x, y), textcoords='offset points', xytext=(0, 6),
                            ha='center', fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    if xticks is not None:
        ax.set_xticks(list(xticks))
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if secondary:
        ax2 = ax.twinx()
        for label, (xs, ys) in secondary.items():
            ax2.plot(xs, ys, marker='s', linestyle='--', color='tab:gray', label=label)
        ax2.set_ylabel(secondary_label)
        h2, l2 = ax2.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, fontsize=8, loc='best')
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
