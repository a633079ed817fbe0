"""The scripts that summarise `chronogem compare` folders (studies/compare_bodies.py and
studies/compare_neighbours.py) and the weight-rule study across bodies (studies/weight_rule_bodies.py), on
synthetic folders whose answers are known in closed form."""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import pytest

from conftest import assert_drawn
from studies import compare_bodies, compare_neighbours, weight_rule, weight_rule_bodies

D = 3
STD = np.array([1.0, 2.0, 0.5])
TRUE_GAUSSIAN = 0.5 * (D * math.log(2 * math.pi * math.e) + 2 * np.log(STD).sum())  # 4.26 nats


def _iid(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, D)) * STD


def _families(n: int, seed: int, size: int = 4, spread: float = 1e-3) -> np.ndarray:
    """``n`` states in families of ``size`` around parents drawn as ``_iid``: resampling's output."""
    parents = _iid(n // size, seed)
    return np.repeat(parents, size, 0) + spread * np.random.default_rng(seed + 99).normal(size=(n, D))


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> str:
    root = str(tmp_path_factory.mktemp("compare_toy"))
    os.makedirs(os.path.join(root, "metrics"))
    for seed in range(2):
        for method, coords, entropy in (("chronogem", _families(800, seed), 1.0 + seed),
                                        ("random", _iid(800, seed + 10), -1.0)):
            np.save(os.path.join(root, "metrics", f"{method}_seed{seed}.coords.npy"), coords.astype(np.float32))
            with open(os.path.join(root, "metrics", f"{method}_seed{seed}.json"), "w") as f:
                json.dump({"method": method, "seed": seed, "entropy": entropy, "entropy_knn": -entropy}, f)
    with open(os.path.join(root, "summary.json"), "w") as f:
        json.dump({"env": "toy", "device": "CPU", "measured_states": 800, "interactions_per_method": 1,
                   "coordinates": ["intrinsic"]}, f)
    return root


def test_gaussian_entropy_matches_the_closed_form() -> None:
    assert compare_neighbours.gaussian_entropy(_iid(20000, 0)) == pytest.approx(TRUE_GAUSSIAN, abs=0.03)


def test_families_read_low_to_knn_at_small_k_but_not_to_the_covariance() -> None:
    """What docs/bodies.md says of ChronoGEM's sets: same spread, tight families, far lower k-NN entropy
    at k = 3 (each state's neighbours are its siblings), and a k past the family size recovers most of it."""
    iid, fam = compare_neighbours.measure(_iid(800, 1), 20), compare_neighbours.measure(_families(800, 1), 20)
    assert abs(fam["gaussian"] - iid["gaussian"]) < 0.3
    assert fam["knn3"] < iid["knn3"] - 10  # siblings 1e-3 apart in 3-D: about 3 log(1e3) nats lower
    assert fam["knn20"] - iid["knn20"] > fam["knn3"] - iid["knn3"] + 5
    assert fam["nn_median"] < 0.01 < iid["nn_median"]


def test_compare_bodies_tables_both_estimators_with_the_paper_ordering(folder: str, tmp_path) -> None:
    out = os.path.join(tmp_path, "bodies")
    assert compare_bodies.main([folder, "--out", out]) == 0
    with open(out + ".json") as f:
        (run,) = json.load(f)
    assert run["entropies"] == {"chronogem": [1.0, 2.0], "random": [-1.0, -1.0]}
    assert run["entropies_knn"] == {"chronogem": [-1.0, -2.0], "random": [1.0, 1.0]}
    assert run["entropies_paper_ordering"]["ordering"] == ["chronogem", "random"]
    assert run["entropies_knn_paper_ordering"]["ordering"] == ["random", "chronogem"]
    text = open(out + ".md").read()
    assert "k-NN entropy" in text and "intrinsic" in text
    assert_drawn(out + ".png")
    assert_drawn(out + "_knn.png")


def test_compare_neighbours_writes_one_row_per_method(folder: str, tmp_path, monkeypatch) -> None:
    out = os.path.join(tmp_path, "neighbours")
    monkeypatch.setattr(sys, "argv", ["compare_neighbours.py", folder, "--out", out])
    compare_neighbours.main()
    with open(out + ".json") as f:
        result = json.load(f)["envs"]["toy"]
    assert sorted(result) == ["chronogem", "random"] and all(len(v) == 2 for v in result.values())
    assert all(abs(r["gaussian"] - TRUE_GAUSSIAN) < 0.3 for v in result.values() for r in v)
    assert open(out + ".md").read().count("| toy |") == 2
    assert_drawn(out + ".png")


def test_weight_rule_bodies_compares_seed_by_seed_and_keeps_collapsed_sets_apart(tmp_path, monkeypatch) -> None:
    rows = [{"variant": "default", "seed": 0, "entropy": 1.0, "entropy_knn": -3.0},
            {"variant": "default", "seed": 1, "entropy": 2.0, "entropy_knn": -1.0},
            {"variant": "capped", "seed": 0, "entropy": 1.5, "entropy_knn": -4.0},
            {"variant": "capped", "seed": 1, "entropy": 1.0, "entropy_knn": 0.0},
            {"variant": "exact", "seed": 0, "entropy": None, "collapsed": "too few states"},
            {"variant": "exact", "seed": 1, "entropy": -9.0}]
    assert weight_rule_bodies.wins(rows, "capped", "default", "entropy") == (1, 2)
    assert weight_rule_bodies.wins(rows, "capped", "default", "entropy_knn") == (1, 2)
    assert weight_rule_bodies.wins(rows, "exact", "default", "entropy") == (0, 1)  # the collapsed seed has none
    assert weight_rule_bodies.values(rows, "exact", "entropy_knn") == {0: None}  # seed 1 was not measured so
    assert weight_rule_bodies.cell(weight_rule_bodies.values(rows, "capped", "entropy")) == "1.25 (1.5 / 1)"
    assert weight_rule_bodies.cell(weight_rule_bodies.values(rows, "exact", "entropy")) == "-9 (collapsed / -9)"
    for body in ("toy_a", "toy_b"):
        os.makedirs(tmp_path / body)
        with open(tmp_path / body / "weight_rule.json", "w") as f:
            json.dump({"env": body, "device": "CPU", "rows": rows}, f)
    monkeypatch.setattr(sys, "argv", ["weight_rule_bodies.py", "toy_a", "toy_b", "--root", str(tmp_path),
                                      "--variants", "default", "capped", "exact"])
    weight_rule_bodies.main()
    md = open(tmp_path / "bodies.md").read()
    assert md.count("| toy_a |") == 3 and "| toy_b | capped | 2 | 1.25 (1.5 / 1) |" in md and "1 of 2" in md
    assert os.path.getsize(tmp_path / "bodies.png") > 0


def test_weight_rule_keeps_the_rows_of_variants_a_call_does_not_measure(tmp_path) -> None:
    """A call for some variants adds to the study: the other variants' rows stay; the random walk, measured
    at its reference's size, goes with that reference."""
    path = tmp_path / "weight_rule.json"
    assert weight_rule.kept_rows(str(path), ["ess_half"]) == []
    rows = [{"variant": v, "seed": s} for v in ("ess_half", "coords_capped", "random_walk") for s in (0, 1)]
    path.write_text(json.dumps({"rows": rows}))
    kept = weight_rule.kept_rows(str(path), ["ess_three_quarters"])
    assert kept == rows
    kept = weight_rule.kept_rows(str(path), ["ess_half", "ess_three_quarters"])
    assert kept == [r for r in rows if r["variant"] == "coords_capped"]
    assert weight_rule.kept_rows(str(path), ["random_walk"]) == kept
