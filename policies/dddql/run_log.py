"""A training run's log.csv and TensorBoard scalars: its columns, repairs for a resumed run,
and the learning curve."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

LOG_COLUMNS = ["elapsed_s", "env_steps", "episodes", "updates", "epsilon", "loss_scout",
               "loss_cleaner", "recent_ptc", "validation_ptc", "env_steps_per_s", "updates_per_s",
               "lr"]

# log.csv column -> TensorBoard tag; env_steps is the step of every scalar, and the rest of the
# columns (elapsed, counters) are in the CSV for whoever needs them
TENSORBOARD_TAGS = {
    "validation_ptc": "ptc/validation",
    "recent_ptc": "ptc/recent_training",
    "loss_scout": "loss/scout",
    "loss_cleaner": "loss/cleaner",
    "epsilon": "schedule/epsilon",
    "lr": "schedule/learning_rate",
    "env_steps_per_s": "speed/env_steps_per_s",
    "updates_per_s": "speed/updates_per_s",
}


class RunLog:
    """One row at a time, to ``<run>/log.csv`` and as scalars to ``<run>/tensorboard/``.

    Use as a context manager. The CSV is appended to (its header written when it is new), and
    a resumed run adds a new event file beside the old ones, which TensorBoard reads as one
    run. The row must have :data:`LOG_COLUMNS`' order; blank cells (no validation this row)
    and NaN (no episode finished yet) give no scalar.
    """

    def __init__(self, run_dir: str | Path):
        from torch.utils.tensorboard import SummaryWriter

        run_dir = Path(run_dir)
        self._file: IO[str] = open(run_dir / "log.csv", "a", newline="")
        self._csv = csv.writer(self._file)
        if self._file.tell() == 0:
            self._csv.writerow(LOG_COLUMNS)
        # flush_secs: a run stopped with Ctrl-C loses at most this much of its curves
        self._tensorboard = SummaryWriter(str(run_dir / "tensorboard"), flush_secs=30)

    def write(self, row: list[Any]) -> None:
        """Append ``row`` to log.csv (flushed) and add its scalars at its env step."""
        if len(row) != len(LOG_COLUMNS):
            raise ValueError(f"a log row has {len(row)} cells, expected {len(LOG_COLUMNS)}")
        self._csv.writerow(row)
        self._file.flush()
        values = dict(zip(LOG_COLUMNS, row, strict=True))
        step = int(values["env_steps"])
        for column, tag in TENSORBOARD_TAGS.items():
            value = _number(values[column])
            if value is not None:
                self._tensorboard.add_scalar(tag, value, step)

    def close(self) -> None:
        self._tensorboard.close()
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _number(cell: Any) -> float | None:
    """A cell as a float, or None for a blank or NaN one (the lr column is text: '0.0001')."""
    if cell is None or cell == "":
        return None
    value = float(cell)
    return None if math.isnan(value) else value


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
        ax.plot(*zip(*val, strict=True), "o-",
                label="validation episodes (as the fleet flies: greedy in Q, loop escape)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("PTC at episode end (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(f"DDDQL learning curve ({log_csv.parent.name})")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
