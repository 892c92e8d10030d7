"""What the sampled points alone say about the class, under distance sampling and under FPS.

    python benchmarks/sampling.py table1/data-distance table1/data-fps

Each argument is a built dataset (``python -m jaxfault.data`` or a Table I grid's
``data-<sampling>``) of the same scans, sampled differently. For every example the script
computes a handful of per-scan statistics of its sampled points, the points a network sees (no
occupancy grid, nothing the sampler did not keep): the 10th / 50th / 90th / 100th percentile of
their range, their height spread, and the fraction of 64 azimuth sectors and of 16 elevation
bands that hold a point. A gradient-boosted tree classifier (scikit-learn, fixed seed) is
trained on those statistics of the train split and scored on the test split. Its accuracy is a
floor on what any network can read from that sampling, with no learning of geometry at all: a
large gap between the two samplings is a property of the sampling, not of a model's setup.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from jaxfault import CLASSES
from jaxfault.data import load_split
from jaxfault.memory import keep_freed_memory

FEATURES = (
    "range p10",
    "range p50",
    "range p90",
    "range max",
    "height std",
    "azimuth sectors",
    "elevation bands",
)


def statistics(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(B, len(FEATURES)) per-example statistics of the valid sampled points."""
    rows = []
    for xyz, ok in zip(points, valid, strict=True):
        xyz = xyz[ok]
        if len(xyz) == 0:
            rows.append(np.zeros(len(FEATURES)))
            continue
        rng = np.linalg.norm(xyz, axis=1)
        flat = np.hypot(xyz[:, 0], xyz[:, 1])
        azimuth = np.floor((np.arctan2(xyz[:, 1], xyz[:, 0]) + np.pi) / (2 * np.pi) * 64)
        elevation = np.degrees(np.arctan2(xyz[:, 2], flat))
        bands = np.floor(np.clip((elevation + 30.0) / 45.0, 0.0, 0.999) * 16)
        rows.append(
            [
                *np.percentile(rng, (10, 50, 90, 100)),
                np.std(xyz[:, 2]),
                len(np.unique(azimuth)) / 64,
                len(np.unique(bands)) / 16,
            ]
        )
    return np.asarray(rows)


def score(data: Path, seed: int) -> dict:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.metrics import confusion_matrix

    train, test = load_split(data, "train"), load_split(data, "test")
    x_train = statistics(train["points"], train["valid"])
    x_test = statistics(test["points"], test["valid"])
    model = HistGradientBoostingClassifier(random_state=seed).fit(x_train, train["label"])
    predicted = model.predict(x_test)
    matrix = confusion_matrix(test["label"], predicted, labels=range(len(CLASSES)))
    recall = matrix.diagonal() / np.maximum(matrix.sum(axis=1), 1)
    medians = {
        name: {f: float(np.median(x_test[test["label"] == c, i])) for i, f in enumerate(FEATURES)}
        for c, name in enumerate(CLASSES)
    }
    return {
        "data": str(data),
        "accuracy": float(np.mean(predicted == test["label"])),
        "recall": dict(zip(CLASSES, recall.tolist(), strict=True)),
        "test_examples": len(predicted),
        "medians": medians,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="+", type=Path, help="built datasets")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    keep_freed_memory()  # as every jaxfault command does
    results = []
    for data in args.data:
        if not (data / "build.json").exists():
            parser.error(f"{data} is not a built dataset (no build.json)")
        sampling = json.loads((data / "build.json").read_text())["config"].get("sampling", "?")
        result = {"sampling": sampling, **score(data, args.seed)}
        results.append(result)
        recall = ", ".join(f"{c} {r:.2f}" for c, r in result["recall"].items())
        print(
            f"{sampling:>9}: {100 * result['accuracy']:.1f} % on "
            f"{result['test_examples']} test examples ({recall})"
        )
        for name, med in result["medians"].items():
            print(f"    {name:>18}: " + ", ".join(f"{f} {v:.2f}" for f, v in med.items()))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
