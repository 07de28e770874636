"""experiments/photos.py card: a report's photo figures go into the packaged model cards only when the
report was made with the shipped segmenter."""

from __future__ import annotations

import json

import pytest


def _record(tmp_path, sha: str | None):
    summary = {"iou_photo": 0.3, "iou_clean": 0.5, "mask_iou": 0.6, "objects": 7}
    split = {**summary, "objects": 130}
    rec = {"machine": {"date": "2026-12-25"},
           "models": {"shipped evolt-small": {"checkpoint": "evolt-small",
                                              "real objects on real photographs": {"summary": summary},
                                              "procedural photo split": {"summary": split}},
                      "retrained": {"checkpoint": "runs/x/checkpoints/best",
                                    "real objects on real photographs": {"summary": summary}}},
           "priors": {"real objects": {"global": 0.1, "category": 0.4},
                      "procedural photo split": {"global": 0.2, "category": 0.4}, "v2 test": {}}}
    if sha is not None:
        rec["segmenter"] = {"sha256": sha, "shipped_by": None}
    path = tmp_path / "photos.json"
    path.write_text(json.dumps(rec))
    return path


def test_card_writes_the_figures_of_the_shipped_segmenter_and_refuses_another(tmp_path, monkeypatch):
    from scripts import experiment

    import volt3d.checkpoint

    photos = experiment("photos")
    cards = tmp_path / "pretrained"
    cards.mkdir()
    (cards / "evolt-small.json").write_text(json.dumps({"pretrained": {"name": "evolt-small"}}))
    monkeypatch.setattr(volt3d.checkpoint, "PRETRAINED_DIR", cards)
    shipped = photos._segmenter()["sha256"]

    for sha in (None, "0" * 64):
        with pytest.raises(SystemExit, match="photos.json.*not the shipped"):
            photos.main(["card", "--record", str(_record(tmp_path, sha))])
    assert "photos" not in json.loads((cards / "evolt-small.json").read_text())["pretrained"]

    assert photos.main(["card", "--record", str(_record(tmp_path, shipped))]) == 0
    card = json.loads((cards / "evolt-small.json").read_text())["pretrained"]
    assert card["name"] == "evolt-small"  # the rest of the card kept
    got = card["photos"]
    assert got["segmenter"]["sha256"] == shipped and got["date"] == "2026-12-25"
    assert got["procedural photo split"]["objects"] == 130
    assert got["real objects on real photographs"]["objects"] == 7
    assert got["priors"]["real objects"] == {"global": 0.1, "category": 0.4}
