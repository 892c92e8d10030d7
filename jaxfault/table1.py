"""The paper's Table I grid: its six (model, sampling) rows, trained and evaluated alike.

    python -m jaxfault.table1 --config configs/table1.py --workdir runs/table1 \
        [--rows hybrid:distance,gcn3d:distance] [--realdata ../shared/realdata] \
        [--config.epochs=10]

``run_table1(base_config, workdir, rows)`` trains each :class:`Row` with
:func:`jaxfault.training.train_and_evaluate` in ``workdir/<row.key>``, evaluates it on its
test split and, where real sweeps are given, on them as ``benchmarks/real.py`` does; then it
writes ``table1.md``, ``table1.json`` and ``confusion.png`` (one panel per row) in `workdir`.
Every row gets the same data (one dataset per sampling, shared), split, epochs, augmentation
and schedule: only the model (and its sampling) differ.

Resumable at two levels: a finished row keeps its results in ``<row.key>/row.json`` and is not
run again; a killed row resumes at its last checkpointed epoch (``train_and_evaluate``), with
the same results as an uninterrupted run.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxfault import C_THRESH, CLASSES
from jaxfault.cli import entry_point
from jaxfault.config import TrainConfig
from jaxfault.io import is_scan_file

__all__ = [
    "EQUAL_ROWS",
    "PAPER_ROWS",
    "PAPER_TABLE1",
    "ROWS",
    "Row",
    "SETTING_ROWS",
    "TABLES",
    "dataset_dir",
    "main",
    "parse_rows",
    "run_table1",
    "table1_markdown",
]

# (model, sampling) -> (accuracy %, parameters) as the paper prints them.
PAPER_TABLE1 = {
    ("cnn", "fps"): (30.62, "3.32 M"),
    ("cnn", "distance"): (67.34, "3.32 M"),
    ("pointnet2", "fps"): (28.28, "1.48 M"),
    ("pointnext", "fps"): (32.64, "0.80 M"),
    ("gcn3d", "distance"): (94.45, "0.89 M"),
    ("hybrid", "distance"): (96.25, "1.08 M"),
}

# The models the CPU options (not in the paper) apply to, and their values in the paper's
# layers.
_OPTION_MODELS = ("hybrid", "gcn3d")
PAPER_LAYERS = {"point_features": False, "pool": "max", "gcn_norm": False, "occupancy": False}


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of the grid.

    Attributes:
      model: a name of :data:`jaxfault.models.MODELS` (``grid``: the grid alone).
      sampling: ``distance`` or ``fps``.
      options: keep the base config's CPU options (the hybrid's ``point_features``, sector
        pooling and ``gcn_norm``; the occupancy branch of the hybrid and the 3D-GCN); False
        gives the paper's layers. The other models have none, so the flag changes only those
        two.
      grid: whether the model reads the firing-grid occupancy through an occupancy branch;
        None: as `options` says for the hybrid and the 3D-GCN (the base config's branch, or
        none in the paper's layers), none for the other baselines, always for ``grid``.
    """

    model: str
    sampling: str
    options: bool = True
    grid: bool | None = None

    def __post_init__(self):
        if self.sampling not in ("distance", "fps"):
            raise ValueError(f"sampling must be distance or fps, got {self.sampling!r}")
        if self.model == "grid" and self.grid is False:
            raise ValueError("the grid row reads the grid")

    def reads_grid(self, base) -> bool:
        """Whether this row's model reads the grid, on the base model config `base`."""
        if self.model == "grid":
            return True
        if self.grid is not None:
            return self.grid
        return self.options and self.model in _OPTION_MODELS and base.occupancy

    def _default_grid(self) -> bool | None:
        return None if self.model == "grid" else self.grid

    @property
    def key(self) -> str:
        key = f"{self.model}-{self.sampling}" + ("" if self.options else "-paper-layers")
        if self._default_grid() is not None:
            key += "-grid" if self.grid else "-nogrid"
        return key

    @property
    def label(self) -> str:
        if self.model == "grid":
            return "grid only"
        label = self.model if self.options else f"{self.model}, paper layers"
        if self._default_grid() is not None:
            label += ", grid" if self.grid else ", no grid"
        return label

    def model_config(self, base):
        config = dataclasses.replace(base, name=self.model)
        if not self.options:
            config = dataclasses.replace(config, **PAPER_LAYERS)
        return dataclasses.replace(config, occupancy=self.reads_grid(base))


PAPER_ROWS = tuple(Row(m, s) for m, s in PAPER_TABLE1)
# The six rows, and the hybrid and the 3D-GCN without the CPU options beside them.
ROWS = PAPER_ROWS + (Row("hybrid", "distance", options=False), Row("gcn3d", "distance", False))
# Equal inputs: every row reads the same grid (the baselines through the same occupancy
# branch, at both samplings), and the grid alone.
EQUAL_ROWS = (
    Row("hybrid", "distance"),
    Row("gcn3d", "distance"),
    *(Row(m, s, grid=True) for m in ("cnn", "pointnet2", "pointnext") for s in ("distance", "fps")),
    Row("grid", "distance"),
)
# The paper's own experiment (one sensor, one mounting: configs/table1_paper.py): its six rows
# in its layers, without the grid, and the hybrid and the 3D-GCN with it beside them.
SETTING_ROWS = (
    Row("cnn", "distance"),
    Row("cnn", "fps"),
    Row("pointnet2", "fps"),
    Row("pointnext", "fps"),
    Row("gcn3d", "distance", options=False),
    Row("hybrid", "distance", options=False),
    Row("gcn3d", "distance", options=False, grid=True),
    Row("hybrid", "distance", options=False, grid=True),
    Row("grid", "distance"),
)
TABLES = {"paper": ROWS, "equal": EQUAL_ROWS, "setting": SETTING_ROWS}


def parse_rows(text: str) -> tuple[Row, ...]:
    """Rows from ``model:sampling[:paper][:grid|:nogrid]`` items separated by commas
    (``paper`` = the paper's layers, without the CPU options; ``grid`` / ``nogrid`` = with or
    without the occupancy branch), e.g. ``hybrid:distance,cnn:fps:grid,grid:distance``, or the
    name of one of :data:`TABLES`."""
    if text.strip() in TABLES:
        return TABLES[text.strip()]
    rows = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        parts = item.split(":")
        flags = parts[2:]
        known = len(parts) >= 2 and set(flags) <= {"paper", "grid", "nogrid"}
        if not known or len(set(flags)) != len(flags) or {"grid", "nogrid"} <= set(flags):
            raise ValueError(f"a row is model:sampling[:paper][:grid|:nogrid], got {item!r}")
        grid = True if "grid" in flags else False if "nogrid" in flags else None
        rows.append(Row(parts[0], parts[1], options="paper" not in flags, grid=grid))
    if not rows:
        raise ValueError("no rows given")
    return tuple(rows)


def dataset_dir(root: Path, base: TrainConfig, sampling: str) -> Path:
    """The dataset of `base`'s data at `sampling`: named by a digest of that data config."""
    data = dataclasses.replace(base.data, sampling=sampling)
    digest = hashlib.sha256(json.dumps(data.to_json(), sort_keys=True).encode()).hexdigest()
    return root / f"data-{sampling}-{digest[:10]}"


def _cell(value, fmt) -> str:
    return "—" if value is None else format(value, fmt)


def table1_markdown(rows: list[dict]) -> str:
    """Markdown table of measured rows beside the paper's figures (— where there is none)."""
    head = (
        "| model | sampling | test accuracy | "
        + " | ".join(f"recall {c.replace('_', ' ')}" for c in CLASSES)
        + " | params | latency / scan (ms) | training (min) | real sweeps accuracy "
        "| real normal sweeps called normal | paper accuracy | paper params |"
    )
    lines = [head, "|" + " --- |" * 2 + " ---: |" * (len(CLASSES) + 8)]
    for r in rows:
        paper = PAPER_TABLE1.get((r["model"], r["sampling"]))
        paper_acc, paper_params = (f"{paper[0]:.2f} %", paper[1]) if paper else ("—", "—")
        recall = r.get("recall", {})
        real = r.get("real") or {}
        normal = f"{real['normal_ok']} of {real['sweeps']}" if "normal_ok" in real else "—"
        lines.append(
            f"| {r.get('label', r['model'])} | {r['sampling']} | {100 * r['accuracy']:.2f} % | "
            + " | ".join(_cell(recall.get(c), ".3f") for c in CLASSES)
            + f" | {r['params']:,} | {_cell(r.get('latency_ms'), '.1f')} | "
            f"{_cell(r.get('train_minutes'), '.1f')} | {_cell(real.get('accuracy'), '.3f')} | "
            f"{normal} | {paper_acc} | {paper_params} |"
        )
    return "\n".join(lines) + "\n"


def _training_minutes(run: Path) -> float:
    """Training wall time of a run: the sum of its epochs' times (survives a resume)."""
    path = run / "metrics.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    return sum(r.get("epoch_seconds", 0.0) for r in records) / 60.0


def _real_results(predictor, clouds: Mapping, draws: int, c_thresh: float) -> dict:
    from jaxfault.realcheck import check_sweeps, summarise

    table = summarise(check_sweeps(predictor, clouds, draws=draws), c_thresh)
    return {
        "accuracy": float(np.mean([t["accuracy"] for t in table.values()])),
        "normal_ok": int(sum(t["normal_ok"] for t in table.values())),
        "sweeps": len(table),
        "draws": draws,
        "per_sweep": {name: t["accuracy"] for name, t in table.items()},
    }


def plot_confusions(rows: Sequence[dict], path: str | os.PathLike) -> None:
    """One figure, one confusion-matrix panel per row (rows = true, columns = predicted)."""
    # A Figure without pyplot: no backend is chosen or switched for the caller.
    from matplotlib.figure import Figure

    n = len(rows)
    cols = min(n, 3)
    height = -(-n // cols)
    fig = Figure(figsize=(4.2 * cols, 4.0 * height))
    axes = fig.subplots(height, cols, squeeze=False)
    short = [c.split("_")[0] for c in CLASSES]
    for ax, row in zip(axes.ravel()[:n], rows, strict=True):
        matrix = np.asarray(row["confusion"])
        ax.imshow(matrix, cmap="Blues")
        for (i, j), value in np.ndenumerate(matrix):
            colour = "white" if value > matrix.max() / 2 else "black"
            ax.text(j, i, int(value), ha="center", va="center", color=colour, fontsize=9)
        ax.set_xticks(range(len(CLASSES)), short, fontsize=8)
        ax.set_yticks(range(len(CLASSES)), short, fontsize=8)
        ax.set_title(
            f"{row.get('label', row['model'])}, {row['sampling']}: {100 * row['accuracy']:.1f} %",
            fontsize=10,
        )
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.supxlabel("predicted")
    fig.supylabel("true")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run_table1(
    base: TrainConfig,
    workdir: str | os.PathLike,
    rows: Sequence[Row] = ROWS,
    *,
    realdata: str | os.PathLike | None = None,
    real_draws: int = 4,
    c_thresh: float = C_THRESH,
    progress: bool = True,
    data_root: str | os.PathLike | None = None,
) -> list[dict]:
    """Trains and evaluates every row (see the module doc); returns their results.

    Args:
      base: the config every row shares (its data, schedule and model widths).
      workdir: the grid's folder.
      rows: which rows, in order.
      realdata: a folder of real sweeps (``../shared/realdata``) to check each row on, with
        `real_draws` draws of each fault generator per sweep; None skips it.
      data_root: the folder of the datasets, one per sampling and data config
        (``data-<sampling>-<digest>``), so that grids of the same data share them (default:
        `workdir`).
    """
    # Imported here: the CLI's --help should not wait for JAX.
    from jaxfault.evaluation import evaluate_predictor
    from jaxfault.io import read_points
    from jaxfault.predict import load_predictor
    from jaxfault.training import train_and_evaluate

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    clouds = None
    if realdata is not None:
        folder = Path(realdata)
        names = sorted(p.name for p in folder.iterdir() if is_scan_file(p))
        clouds = {name: read_points(folder / name) for name in names}
    results = []
    for row in rows:
        run = workdir / row.key
        done = run / "row.json"
        if done.exists():
            results.append(json.loads(done.read_text()))
            continue
        data_dir = dataset_dir(Path(data_root or workdir), base, row.sampling)
        config = dataclasses.replace(
            base,
            data=dataclasses.replace(base.data, sampling=row.sampling),
            data_dir=str(data_dir),
            model=row.model_config(base.model),
        )
        train_and_evaluate(config, run, progress=progress)
        predictor = load_predictor(run)
        report = evaluate_predictor(predictor, data_dir, run)
        result = {
            "model": row.model,
            "sampling": row.sampling,
            "options": row.options,
            "label": row.label,
            "accuracy": report["accuracy"],
            "recall": {c: report["per_class"][c]["recall"] for c in CLASSES},
            "confusion": report["confusion_matrix"]["counts"],
            "params": report["params"],
            "latency_ms": report["latency"]["mean_ms"],
            "train_minutes": _training_minutes(run),
            "real": _real_results(predictor, clouds, real_draws, c_thresh) if clouds else None,
            "run": str(run),
        }
        done.write_text(json.dumps(result, indent=2))
        results.append(result)
    (workdir / "table1.json").write_text(json.dumps(results, indent=2))
    (workdir / "table1.md").write_text(table1_markdown(results))
    plot_confusions(results, workdir / "confusion.png")
    return results


@entry_point
def main(argv=None) -> int:
    from jaxfault.cli import log_to_stderr
    from jaxfault.config import load_config, overrides_help
    from jaxfault.memory import keep_freed_memory

    parser = argparse.ArgumentParser(
        prog="python -m jaxfault.table1",
        description="Train and evaluate the paper's Table I rows at the size of --config, "
        "writing table1.md, table1.json and confusion.png in --workdir (resumable: run it "
        "again).",
        epilog=overrides_help(Path(__file__).resolve().parents[1] / "configs"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--config", required=True, help="the config every row shares")
    parser.add_argument("--workdir", required=True, help="the grid's folder")
    parser.add_argument(
        "--rows",
        default="paper",
        help="a table (paper: the paper's six rows and the hybrid and 3D-GCN in the paper's "
        "layers; equal: every row with the grid branch, and the grid alone; setting: the "
        "paper's own experiment, with configs/table1_paper.py) or rows "
        "model:sampling[:paper][:grid|:nogrid] (paper = without the CPU options; default: "
        "%(default)s)",
    )
    parser.add_argument(
        "--data-root",
        help="where each sampling's dataset is built and found (default: --workdir); grids of "
        "the same data config share it",
    )
    parser.add_argument("--realdata", help="also check every row on the real sweeps of this folder")
    parser.add_argument(
        "--real-draws", type=int, default=4, help="draws per fault on a real sweep (default 4)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args, rest = parser.parse_known_args(argv)
    log_to_stderr()
    keep_freed_memory()
    unknown = [r for r in rest if not r.startswith("--config.")]
    if unknown:
        parser.error(f"unrecognised arguments {unknown}")
    config = load_config(args.config, [r[len("--config.") :] for r in rest], kind=TrainConfig)
    run_table1(
        config,
        args.workdir,
        parse_rows(args.rows),
        realdata=args.realdata,
        real_draws=args.real_draws,
        progress=not args.no_progress,
        data_root=args.data_root,
    )
    print((Path(args.workdir) / "table1.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
