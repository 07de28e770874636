"""experiments/photos.py card: a report's photo figures go into the packaged model cards only when the
report was made with the shipped segmenter."""

from __future__ import annotations

import json

import pytest


def _record(tmp_path, sha: str | None, side: int | None = None):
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
        rec["segmenter"] = {"sha256": sha, "shipped_by": None, **({"read_side": side} if side else {})}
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
    shipped, side = photos._segmenter()["sha256"], photos._segmenter()["read_side"]

    # no segmenter recorded; other weights; the shipped weights reading photos at another side; a record
    # without a side was made at 192 px, the only side before READ_SIDE was kept
    other = None if side != 192 else 160
    for sha, at in ((None, None), ("0" * 64, side), (shipped, side + 32), (shipped, other)):
        with pytest.raises(SystemExit, match="photos.json.*not the shipped"):
            photos.main(["card", "--record", str(_record(tmp_path, sha, at))])
    assert "photos" not in json.loads((cards / "evolt-small.json").read_text())["pretrained"]
    assert photos.same_segmenter({"sha256": shipped}, {"sha256": shipped, "read_side": 192})

    assert photos.main(["card", "--record", str(_record(tmp_path, shipped, side))]) == 0
    card = json.loads((cards / "evolt-small.json").read_text())["pretrained"]
    assert card["name"] == "evolt-small"  # the rest of the card kept
    got = card["photos"]
    assert got["segmenter"]["sha256"] == shipped and got["date"] == "2026-12-25"
    assert got["procedural photo split"]["objects"] == 130
    assert got["real objects on real photographs"]["objects"] == 7
    assert got["priors"]["real objects"] == {"global": 0.1, "category": 0.4}
