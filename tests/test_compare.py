"""volt3d.compare: the paired rule that decides whether a candidate replaces what ships."""

import numpy as np
import pytest

from volt3d.compare import paired, verdict, z_for


def _scores(seed: int, n: int = 256) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.5, 0.95, n)


def test_paired_delta_and_standard_error():
    a = np.array([0.5, 0.6, 0.7, 0.8])
    d = np.array([0.01, 0.03, -0.01, 0.05])
    p = paired(a, a + d)
    assert p["n"] == 4
    assert p["delta"] == pytest.approx(0.02)
    assert p["se"] == pytest.approx(np.std(d, ddof=1) / 2)


def test_small_consistent_gain_ships_where_every_set_rule_would_not():
    """Per-sample noise around a +0.004 gain: one set's mean falls a little, yet the pooled gain is
    beyond the noise of the paired differences and no set falls beyond its own."""
    base = {f"set {k}": _scores(k) for k in range(4)}
    rng = np.random.default_rng(9)
    cand = {k: v + 0.004 + rng.normal(0, 0.004, v.size) for k, v in base.items()}
    cand["set 0"] = base["set 0"] - 0.0005 + rng.normal(0, 0.004, 256)
    v = verdict(base, cand)
    assert v["sets"]["set 0"]["delta"] < 0 and v["falls"] == []
    assert v["ships"] and v["lower"] > 0 and "better" in v["why"]


def test_noise_alone_does_not_ship():
    base = {f"set {k}": _scores(k) for k in range(4)}
    rng = np.random.default_rng(3)
    cand = {k: v + rng.normal(0, 0.05, v.size) for k, v in base.items()}
    v = verdict(base, cand)
    assert not v["ships"] and v["lower"] < 0 < v["lower"] + 2 * v["z"] * v["se"] + 1e-9


def test_a_real_fall_on_one_set_refuses_a_larger_gain_elsewhere():
    base = {f"set {k}": _scores(k) for k in range(3)}
    cand = {k: v + 0.03 for k, v in base.items()}
    cand["set 2"] = base["set 2"] - 0.02 + np.random.default_rng(1).normal(0, 0.002, 256)
    v = verdict(base, cand)
    assert v["delta"] > 0 and v["falls"] == ["set 2"] and not v["ships"]
    assert "set 2" in v["why"]


def test_z_for_candidates_and_bad_input():
    assert z_for(1) == pytest.approx(1.96, abs=1e-3)
    assert z_for(2) == pytest.approx(2.241, abs=1e-3)
    with pytest.raises(ValueError, match="at least 1"):
        z_for(0)
    with pytest.raises(ValueError, match="same sets"):
        verdict({"a": [0.1, 0.2]}, {"b": [0.1, 0.2]})
    with pytest.raises(ValueError, match="equal 1-D"):
        paired([0.1, 0.2], [0.1, 0.2, 0.3])


def test_segmenter_meshes_decide_pools_records_and_refuses_old_ones(tmp_path):
    """experiments/segmenter_meshes.py --decide: the sets of two records (other backgrounds) pooled, the
    ', no colour' rows left out, Bonferroni's z for the two candidates; a record without per-composite
    IoUs is refused by name."""
    import json

    from scripts import experiment

    mod = experiment("segmenter_meshes")
    rng = np.random.default_rng(0)
    paths = []
    for k, bg in enumerate(("backgrounds-2", "backgrounds-salient")):
        base = _scores(k)
        ious = {"stage8": {"over photographs": base.tolist()},
                "stage8, no colour": {"over photographs": (base - 0.02).tolist()},
                "good": {"over photographs": (base + 0.01 + rng.normal(0, 0.01, 256)).tolist()},
                "bad": {"over photographs": (base - 0.01).tolist()}}
        paths.append(tmp_path / f"r{k}.json")
        paths[-1].write_text(json.dumps({"backgrounds": bg, "ious": ious}))
    out = mod.decide(paths, "stage8")
    assert sorted(out["verdicts"]) == ["bad", "good"] and out["z"] == pytest.approx(2.241, abs=1e-3)
    good = out["verdicts"]["good"]
    sets = [f"{bg}: over photographs" for bg in ("backgrounds-2", "backgrounds-salient")]
    assert sorted(good["sets"]) == sets
    assert good["ships"] and not out["verdicts"]["bad"]["ships"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"rows": {}}))
    with pytest.raises(ValueError, match="old.json.*per-composite"):
        mod.decide([old], "stage8")
    with pytest.raises(ValueError, match="stage9"):
        mod.decide(paths, "stage9")
