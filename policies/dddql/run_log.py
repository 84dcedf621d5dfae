"""A training run's log.csv: its columns, repairs for a resumed run, and the learning curve."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

LOG_COLUMNS = ["elapsed_s", "env_steps", "episodes", "updates", "epsilon", "loss_scout",
               "loss_cleaner", "recent_ptc", "validation_ptc", "env_steps_per_s", "updates_per_s",
               "lr"]


def upgrade_log_header(log_csv: Path) -> None:
    """A log written before a column was added gets the current header (old rows padded with
    blanks), so that a resumed run appends rows that line up with it."""
    if not log_csv.is_file():
        return
    with open(log_csv, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or rows[0] == LOG_COLUMNS:
        return
    if rows[0] != LOG_COLUMNS[: len(rows[0])]:
        raise ValueError(f"{log_csv}: unexpected columns {rows[0]}, expected {LOG_COLUMNS}")
    pad = [""] * (len(LOG_COLUMNS) - len(rows[0]))
    with open(log_csv, "w", newline="") as fh:
        csv.writer(fh).writerows([LOG_COLUMNS] + [r + pad for r in rows[1:]])


def drop_log_rows_after(log_csv: Path, elapsed: float) -> int:
    """Remove the rows logged after ``elapsed`` seconds (a run interrupted after its last
    checkpoint logged on, then the resume went back to that checkpoint), so that the log holds
    one timeline; -> how many rows were dropped."""
    if not log_csv.is_file():
        return 0
    with open(log_csv, newline="") as fh:
        header, *rows = [r for r in csv.reader(fh) if r]
    try:
        kept = [r for r in rows if float(r[0]) <= elapsed]
    except ValueError as exc:
        raise ValueError(f"{log_csv}: a row's elapsed_s is not a number ({exc}); the log is "
                         f"damaged: repair or move it before resuming") from None
    if len(kept) < len(rows):
        with open(log_csv, "w", newline="") as fh:
            csv.writer(fh).writerows([header, *kept])
    return len(rows) - len(kept)


def plot_learning_curve(log_csv: Path, png: Path) -> None:
    """Training PTC (recent episodes) and validation PTC against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    with open(log_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    steps = np.array([float(r["env_steps"]) for r in rows])
    recent = np.array([float(r["recent_ptc"]) for r in rows])
    val = [(float(r["env_steps"]), float(r["validation_ptc"])) for r in rows if r["validation_ptc"]]
    fig = Figure(figsize=(8, 4.5))
    ax = fig.add_subplot()
    ax.plot(steps, recent, label="training episodes (last 200, with exploration)", alpha=0.6)
    if val:
        ax.plot(*zip(*val, strict=True), "o-", label="validation episodes (greedy in Q)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("PTC at episode end (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(f"DDDQL learning curve ({log_csv.parent.name})")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
