"""The NCD's evaluation on datagen folders (models/evaluate.py) and its report."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from ncd_bench.models.evaluate import evaluate_ncd, ncd_eval_markdown
from ncd_bench.models.network import NCDGraspNet


def test_evaluate_ncd_reports_every_kind_of_grasp(dataset: Path) -> None:
    torch.manual_seed(0)
    results = evaluate_ncd(NCDGraspNet().eval(), {"seen": dataset}, max_scenes=1, progress=False)
    entry = results["seen"]
    assert entry["scenes"] == 1
    for det in ("ncd", "exact_on_observed_cloud"):
        assert entry["candidates"][det]["n"] > 0
        # "all" is the surface pairs and the near misses together
        kinds = [entry[k][det] for k in ("all", "surface", "near_miss")]
        everything, surface, near = kinds
        assert all(m["n"] > 0 for m in kinds), det
        assert everything["n"] == surface["n"] + near["n"]
        assert everything["positives"] == surface["positives"] + near["positives"]
        weighted = surface["accuracy"] * surface["n"] + near["accuracy"] * near["n"]
        assert everything["accuracy"] == pytest.approx(weighted / everything["n"])
    # The exact check on the observed cloud tells the surface pairs apart (0.97 measured) but
    # not the near misses, which differ below the cloud's resolution (0.54 measured).
    exact = {
        k: entry[k]["exact_on_observed_cloud"]["balanced_accuracy"]
        for k in ("surface", "near_miss")
    }
    assert exact["surface"] > 0.9 and exact["near_miss"] < 0.7, exact
    assert entry["candidates"]["exact_on_noise_free_cloud"]["n"] == entry["candidates"]["ncd"]["n"]
    assert "exact_on_noise_free_cloud" not in entry["surface"]
    md = ncd_eval_markdown(results)
    assert "candidates" in md and "without noise" in md
