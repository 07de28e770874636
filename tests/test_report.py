"""Tables 2 and 3 from synthetic evaluation results; the self-contained HTML report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from volt3d import report

CATS = {"02691156": "aeroplane", "03001627": "chair", "04530566": "watercraft"}


def evaluation(name: str, iou: dict[str, float], f: dict[str, float], views=(1, 12, 24)) -> dict:
    """An evaluation result as volt3d evaluate writes it; n = 1, 2, 3 objects per category."""
    per_view = {}
    for v in views:
        scale = v / 24  # fewer views, lower scores
        per_cat = {tid: {"name": CATS[tid], "n": i + 1, "iou": iou[tid] * scale, "fscore": f[tid] * scale}
                   for i, tid in enumerate(CATS)}
        n = sum(c["n"] for c in per_cat.values())
        per_view[str(v)] = {
            "n": n,
            "iou": sum(c["n"] * c["iou"] for c in per_cat.values()) / n,
            "iou_class_mean": float(np.mean([c["iou"] for c in per_cat.values()])),
            "iou_max_over_thresholds": max(c["iou"] for c in per_cat.values()),
            "fscore": sum(c["n"] * c["fscore"] for c in per_cat.values()) / n,
            "per_category": per_cat,
        }
    return {"model": {"name": name, "preset": "small", "overrides": {}}, "checkpoint": f"runs/{name}/best",
            "threshold": 0.3, "threshold_source": "val", "thresholds": [0.2, 0.3, 0.4, 0.5],
            "val_iou": {"0.2": 0.5, "0.3": 0.6, "0.4": 0.55, "0.5": 0.5}, "per_view": per_view}


@pytest.fixture
def results():
    volt = evaluation("volt", {"02691156": 0.719, "03001627": 0.645, "04530566": 0.670},
                      {"02691156": 0.604, "03001627": 0.339, "04530566": 0.456})
    evolt = evaluation("evolt", {"02691156": 0.741, "03001627": 0.681, "04530566": 0.660},
                       {"02691156": 0.636, "03001627": 0.373, "04530566": 0.494})
    return {"VolT": volt, "EVolT": evolt}


def rows_of(md: str) -> dict[str, list[str]]:
    out = {}
    for line in md.splitlines():
        if line.startswith("| ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            out.setdefault(cells[0], cells[1:])
    return out


def test_table2_per_category_and_overall(results):
    md = report.results_tables(results)
    assert "24-view" in md and "Table 3" in md
    rows = rows_of(md)
    assert rows["Category"] == ["IoU VolT", "IoU EVolT", "F-Score@1% VolT", "F-Score@1% EVolT"]
    # the best of each metric is bold; the other is not
    assert rows["aeroplane"] == ["0.719", "**0.741**", "0.604", "**0.636**"]
    assert rows["watercraft"] == ["**0.670**", "0.660", "0.456", "**0.494**"]
    # sample-weighted overall: (1·0.741 + 2·0.681 + 3·0.660) / 6, bold (VolT's is 0.6698)
    ow = rows["**Overall** (sample-weighted)"]
    assert ow[1] == f"**{(0.741 + 2 * 0.681 + 3 * 0.660) / 6:.3f}**" and not ow[0].startswith("**")
    assert rows["Overall (class mean)"][1].strip("*") == f"{np.mean([0.741, 0.681, 0.660]):.3f}"
    assert any(k.startswith("IoU, max over thresholds") for k in rows)
    assert "t = 0.3 chosen on val" in md


def test_table3_per_view_counts(results):
    md = report.results_tables(results)
    t3 = md[md.index("Table 3"):]
    rows = [line for line in t3.splitlines() if line.startswith("| ")]
    assert rows[0].replace(" ", "") == "|Views|24|12|1|"
    evolt_iou = [r for r in rows if r.startswith("| EVolT")][1]  # F block first, IoU second
    cells = [c.strip().strip("*") for c in evolt_iou.strip("|").split("|")[1:]]
    expect = results["EVolT"]["per_view"]
    assert cells == [f"{expect[v]['iou']:.3f}" for v in ("24", "12", "1")]


def test_single_evaluation_and_errors(results):
    md = report.results_tables(results["EVolT"])
    assert "IoU EVolT (small)" in md
    with pytest.raises(ValueError, match="per_view"):
        report.results_tables({"x": {"model": {}}})


def make_run(tmp_path, name, ev, with_analysis=True):
    run = tmp_path / name
    (run / "analysis").mkdir(parents=True)
    (run / "eval").mkdir()
    (run / "eval" / "results.json").write_text(json.dumps(ev))  # where volt3d evaluate writes it
    (run / "config.json").write_text(json.dumps({"model": ev["model"]["name"], "lr": 1e-4}))
    (run / "command.txt").write_text(f"volt3d train --model {ev['model']['name']} --out runs/{name}\n")
    lines = [json.dumps({"step": s, "epoch": s // 10, "loss": 1.0 / (s + 1)}) for s in range(30)]
    lines += [json.dumps({"split": "val", "step": s, "epoch": s // 10,
                          "val_iou": {"0.3": 0.1 * s / 10, "0.4": 0.09 * s / 10}}) for s in (10, 20, 30)]
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n{\"step\": 31, \"lo")  # torn last line
    if with_analysis:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(2, 2))
        plt.plot([0, 1], [1, 0])
        fig.savefig(run / "analysis" / "divergence.png")
        plt.close(fig)
        (run / "analysis" / "analysis.json").write_text(json.dumps(
            {"models": {ev["model"]["name"]: {"divergence": {"mean": [0.3, 0.2], "std": [0.05, 0.04]}}}}))
    return run


def test_write_report(tmp_path, results):
    runs = [make_run(tmp_path, "volt", results["VolT"]), make_run(tmp_path, "evolt", results["EVolT"], False)]
    out = tmp_path / "report"
    page = report.write_report(runs, out)
    html, md = page.read_text(), (out / "report.md").read_text()
    assert html.count("<table>") >= 3  # Table 2, Table 3, divergence
    assert "aeroplane" in html and "<b>0.741</b>" in html
    assert "data:image/png;base64," in html
    assert not any(tag in html for tag in ("<link", "<script", 'src="http', "href="))  # self-contained
    assert html.count("<img") == 3  # two curve plots + one analysis figure
    assert "volt3d train --model evolt" in html and "&quot;lr&quot;" in html
    assert "0.3 ± 0.05" in md and "Evaluation: `eval/results.json`" in md
    assert "![divergence](../volt/analysis/divergence.png)" in md
    assert (out / "curves_volt.png").stat().st_size > 1000
    assert "| Category | IoU VolT (small) | IoU EVolT (small) |" in md


def test_training_curves(tmp_path):
    png = tmp_path / "c.png"
    assert report.plot_training_curves([{"step": 1, "epoch": 0}], png) is None and not png.exists()
    records = [{"step": 1, "val_iou": {"0.3": 0.5}}, {"step": 2, "val_iou": 0.6}]
    assert report.plot_training_curves(records, png) == png
    assert png.stat().st_size > 1000


def test_write_report_missing_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        report.write_report([tmp_path / "nope"], tmp_path / "out")
