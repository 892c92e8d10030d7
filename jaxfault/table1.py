"""The paper's Table I grid: every model x (distance, FPS) sampling, trained and evaluated.

``run_table1(base_config, workdir, models, samplings)`` trains each cell with
:func:`jaxfault.training.train_and_evaluate` in ``workdir/<model>-<sampling>`` (resumable like
any run), evaluates it on its test split, and writes ``table1.md`` beside the paper's figures.
Cells with the same sampling share one dataset.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from jaxfault.evaluation import evaluate_predictor
from jaxfault.predict import load_predictor
from jaxfault.training import TrainConfig, train_and_evaluate

__all__ = ["PAPER_TABLE1", "run_table1", "table1_markdown"]

# (model, sampling) -> (accuracy %, parameters) as the paper prints them.
PAPER_TABLE1 = {
    ("cnn", "fps"): (30.62, "3.32 M"),
    ("cnn", "distance"): (67.34, "3.32 M"),
    ("pointnet2", "fps"): (28.28, "1.48 M"),
    ("pointnext", "fps"): (32.64, "0.80 M"),
    ("gcn3d", "distance"): (94.45, "0.89 M"),
    ("hybrid", "distance"): (96.25, "1.08 M"),
}


def table1_markdown(rows: list[dict]) -> str:
    """Markdown table of measured cells next to the paper's (— where the paper has none)."""
    lines = [
        "| model | sampling | accuracy (ours) | params (ours) | accuracy (paper) "
        "| params (paper) |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        paper = PAPER_TABLE1.get((r["model"], r["sampling"]))
        paper_acc, paper_params = (f"{paper[0]:.2f} %", paper[1]) if paper else ("—", "—")
        lines.append(
            f"| {r['model']} | {r['sampling']} | {100 * r['accuracy']:.2f} % | "
            f"{r['params']:,} | {paper_acc} | {paper_params} |"
        )
    return "\n".join(lines) + "\n"


def run_table1(
    base: TrainConfig,
    workdir: str | os.PathLike,
    models: tuple[str, ...] = ("hybrid", "gcn3d", "pointnet2", "pointnext", "cnn"),
    samplings: tuple[str, ...] = ("distance", "fps"),
    *,
    progress: bool = True,
) -> list[dict]:
    workdir = Path(workdir)
    rows = []
    for sampling in samplings:
        data = dataclasses.replace(base.data, sampling=sampling)
        data_dir = workdir / f"data-{sampling}"
        for name in models:
            config = dataclasses.replace(
                base,
                data=data,
                data_dir=str(data_dir),
                model=dataclasses.replace(base.model, name=name),
            )
            run = workdir / f"{name}-{sampling}"
            train_and_evaluate(config, run, progress=progress)
            report = evaluate_predictor(load_predictor(run), data_dir, run)
            rows.append(
                {
                    "model": name,
                    "sampling": sampling,
                    "accuracy": report["accuracy"],
                    "params": report["params"],
                    "run": str(run),
                }
            )
    (workdir / "table1.json").write_text(json.dumps(rows, indent=2))
    (workdir / "table1.md").write_text(table1_markdown(rows))
    return rows
