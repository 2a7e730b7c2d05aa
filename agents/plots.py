"""Learning-curve figure of a run: evaluation return and success rate against env steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def plot_learning_curve(history: list[dict[str, Any]], path: Path, title: str) -> None:
    """Write a two-panel PNG (mean return, success rate) of the evaluation history."""
    # matplotlib's object API, no pyplot: no GUI backend, and a figure that nothing global holds.
    # Imported here, where the figure is drawn: the import is up to a second of a run's start-up.
    from matplotlib.figure import Figure

    steps = [h["env_steps"] for h in history]
    fig = Figure(figsize=(10, 3.8))
    ax_ret, ax_succ = fig.subplots(1, 2)
    ax_ret.plot(steps, [h["mean_return"] for h in history], marker="o")
    ax_ret.set(xlabel="env steps", ylabel="mean evaluation return", title="return")
    ax_succ.plot(steps, [h["success_rate"] for h in history], marker="o", color="tab:green")
    ax_succ.set(xlabel="env steps", ylabel="success rate", ylim=(-0.02, 1.02), title="success")
    for ax in (ax_ret, ax_succ):
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
