"""Evaluation the way the paper reports it, and beyond.

``evaluate_predictor(predictor, data_dir, out_dir)`` runs the test split and writes
``report.json`` (accuracy, per-class precision / recall / F1, confusion matrix with rows = true
and columns = predicted class, parameter count, mean and p95 latency per scan at batch 1) and
``confusion.png``.
"""

from __future__ import annotations

import json
import logging
import os
import statistics
import time
from pathlib import Path

import jax
import numpy as np
from scipy.stats import binomtest
from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

from jaxfault import CLASSES
from jaxfault.data import load_split
from jaxfault.predict import Predictor

logger = logging.getLogger(__name__)

# Below this many examples an accuracy is too rough to quote: its 95 % interval is wider than
# about +-0.06 even near 0.95, and a perfect score on a handful says little.
SMALL_SPLIT = 100

__all__ = ["evaluate_predictor", "plot_confusion"]


def _probabilities(predictor: Predictor, data: dict, batch: int) -> np.ndarray:
    out = []
    n = len(data["label"])
    for i in range(0, n, batch):
        arrays = [data[k][i : i + batch] for k in ("points", "valid", "grid")]
        pad = batch - len(arrays[0])
        if pad:  # one compiled shape for every batch
            arrays = [np.concatenate([a, np.zeros((pad, *a.shape[1:]), a.dtype)]) for a in arrays]
        out.append(np.asarray(predictor.predict(*arrays))[: batch - pad])
    return np.concatenate(out)


def _latency(predictor: Predictor, data: dict, samples: int) -> dict:
    """Per-scan latency at batch 1 (preprocessed input already on the host), seconds."""
    jax.block_until_ready(
        predictor.predict(data["points"][:1], data["valid"][:1], data["grid"][:1])
    )
    times = []
    for i in range(min(samples, len(data["label"]))):
        p, v, g = (data[k][i : i + 1] for k in ("points", "valid", "grid"))
        start = time.perf_counter()
        jax.block_until_ready(predictor.predict(p, v, g))
        times.append(time.perf_counter() - start)
    return {
        "mean_ms": 1e3 * statistics.mean(times),
        "p95_ms": 1e3 * float(np.percentile(times, 95)),
        "samples": len(times),
    }


def plot_confusion(matrix: np.ndarray, path: str | os.PathLike, title: str) -> None:
    """Saves `matrix` (rows true, columns predicted) as an image: counts and row shares."""
    # A Figure without pyplot: no backend is chosen or switched for the caller.
    from matplotlib.figure import Figure

    norm = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
    fig = Figure(figsize=(6.5, 5.5), layout="constrained")
    ax = fig.subplots()
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    names = [c.replace("_", "\n") for c in CLASSES]
    ax.set_xticks(range(len(CLASSES)), names)
    ax.set_yticks(range(len(CLASSES)), names)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for i in range(len(CLASSES)):
        for j in range(len(CLASSES)):
            ax.text(
                j,
                i,
                f"{matrix[i, j]}\n{100 * norm[i, j]:.1f}%",
                ha="center",
                va="center",
                color="white" if norm[i, j] > 0.6 else "black",
                fontsize=9,
            )
    ax.set_title(title)
    fig.savefig(path, dpi=110)


def evaluate_predictor(
    predictor: Predictor,
    data_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    split: str = "test",
    batch_size: int = 32,
    latency_samples: int = 100,
) -> dict:
    """Evaluates on a split of a built dataset and writes report.json and confusion.png."""
    data = load_split(data_dir, split)
    probs = _probabilities(predictor, data, batch_size)
    predicted = np.argmax(probs, axis=1)
    labels = data["label"].astype(int)
    classes = list(range(len(CLASSES)))
    precision, recall, f1, support = precision_recall_fscore_support(
        labels, predicted, labels=classes, zero_division=0
    )
    matrix = confusion_matrix(labels, predicted, labels=classes)
    params = predictor.meta.get("params")
    correct = int(np.sum(predicted == labels))
    interval = binomtest(correct, len(labels)).proportion_ci(method="wilson")
    report = {
        "split": split,
        "examples": int(len(labels)),
        "accuracy": correct / len(labels),
        "accuracy_interval": [float(interval.low), float(interval.high)],
        "per_class": {
            name: {
                "precision": float(precision[i]),
                "recall": float(recall[i]),
                "f1": float(f1[i]),
                "support": int(support[i]),
            }
            for i, name in enumerate(CLASSES)
        },
        "confusion_matrix": {
            "rows": "true",
            "columns": "predicted",
            "classes": list(CLASSES),
            "counts": matrix.tolist(),
        },
        "params": params,
        "model": predictor.config.model.name,
        "n_input": predictor.config.data.n_input,
        "latency": _latency(predictor, data, latency_samples),
        "device": jax.devices()[0].device_kind,
    }
    if len(labels) < SMALL_SPLIT:
        logger.warning(
            "the %s split holds only %d examples: accuracy %.3f lies anywhere in %.2f-%.2f "
            "(95 %% interval); evaluate on more sweeps before quoting it",
            split,
            len(labels),
            report["accuracy"],
            interval.low,
            interval.high,
        )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2))
    plot_confusion(
        matrix,
        out_dir / "confusion.png",
        f"{report['model']}, {split} accuracy {100 * report['accuracy']:.2f}%",
    )
    return report
