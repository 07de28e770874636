"""The paper reproduction (``volt3d.paper``): the plan end to end in its quick form, resumption, the
verdict logic on synthetic numbers, the sizing, the reference numbers and the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from volt3d import paper
from volt3d.cli import main


@pytest.fixture(scope="module")
def quick(tmp_path_factory, sample_root):
    """The quick plan executed once: 2 categories × 5 objects, EVolT and VolT, 3 steps, 1 and 3 views."""
    root = tmp_path_factory.mktemp("paper")
    plan = paper.quick_plan(out=str(root / "runs"), results=str(root / "results"), doc=str(root / "doc.md"),
                            real_root=str(sample_root))
    return plan, paper.run_plan(plan, command="volt3d paper --quick")


def test_quick_plan_writes_tables_claims_figures_and_document(quick):
    plan, summary = quick
    res = plan.results
    for name in ("paper.json", "tables.md", "claims.md", "views.png", "bars.png", "divergence.png",
                 "attention.png", "qualitative.png", "sim2real.png"):
        assert (Path(res) / name).is_file(), name
    saved = json.loads((Path(res) / "paper.json").read_text())
    assert [c["claim"] for c in saved["claims"]] == ["C1", "C2", "C3", "C4", "C5"]
    verdict = {c["claim"]: c["verdict"] for c in saved["claims"]}
    assert verdict["C4"] == "holds"  # parameter counts of the paper presets, measured on the meta device
    assert verdict["C3"] == verdict["C5"] == "not measured"  # no Pix2Vox-A, one depth in the quick plan
    assert saved["dataset"]["sha256"] == paper.dataset_checksum(plan.data)
    assert saved["dataset"]["split"] == {"train": 6, "val": 2, "test": 2}
    for run in paper.plan_runs(plan):
        marker = json.loads((plan.run_dir(run.name) / "paper-train.json").read_text())
        assert marker["steps"] == marker["steps_planned"] == plan.steps and marker["stopped"] == "max_steps"
        ev = json.loads((plan.run_dir(run.name) / "eval" / "results.json").read_text())
        assert sorted(map(int, ev["per_view"])) == [1, 3] and ev["threshold_source"] == "val"
    assert set(summary["iou"]) == set(summary["real"]) == {"evolt", "volt"}
    assert set(summary["divergence"]) == {"volt", "evolt"} and len(summary["divergence"]["evolt"]) == 4
    tables = (Path(res) / "tables.md").read_text()
    assert "Table 2" in tables and "Table 3" in tables and "Pix2Vox-A" in tables  # Table 1 lists the paper's
    doc = Path(plan.doc).read_text()
    assert saved["dataset"]["sha256"] in doc and "## Verdicts" in doc and "0.738" in doc  # the paper's EVolT
    assert "](results/qualitative.png)" in doc and "In progress" not in doc and saved["missing"] == []
    assert "## The paper's ranking, pair by pair" in doc and "## Every system against the shape priors" in doc


def test_second_call_skips_finished_runs(quick, monkeypatch):
    plan, _ = quick

    def refuse(*args, **kwargs):
        raise AssertionError("a finished run was trained or evaluated again")

    monkeypatch.setattr("volt3d.engine.train", refuse)
    monkeypatch.setattr("volt3d.evaluation.evaluate", refuse)
    weights = {r.name: plan.run_dir(r.name) / "checkpoints" / "best" / "model.safetensors"
               for r in paper.plan_runs(plan)}
    before = {k: p.stat().st_mtime_ns for k, p in weights.items()}
    again = paper.run_plan(plan)
    assert {k: p.stat().st_mtime_ns for k, p in weights.items()} == before
    assert again["iou"] == quick[1]["iou"] and again["dataset"]["sha256"] == quick[1]["dataset"]["sha256"]


def test_interrupted_run_resumes(quick, monkeypatch):
    plan, _ = quick
    run = next(r for r in paper.plan_runs(plan) if r.name == "volt")
    (plan.run_dir("volt") / "paper-train.json").unlink()  # as if stopped before the run finished
    calls = []
    monkeypatch.setattr("volt3d.engine.train", lambda cfg, resume, command: calls.append((cfg, resume)))
    info = paper.train_run(plan, run)
    ((cfg, resume),) = calls
    assert resume is True and cfg.model == "volt" and cfg.max_steps == plan.steps
    assert cfg.out_dir == str(plan.run_dir("volt")) and cfg.batch_size == plan.train["batch_size"]
    assert info["steps"] == plan.steps and (plan.run_dir("volt") / "paper-train.json").is_file()


def test_run_names_and_unknown_only(tmp_path):
    plan = paper.paper_plan(out=str(tmp_path))
    names = [r.name for r in paper.plan_runs(plan)]
    assert names[:7] == list(paper.PAPER_MODELS) and "evolt-seed1" in names
    assert {"volt-L2", "volt-L6", "volt-L8", "evolt-L2", "evolt-L6", "evolt-L8"} <= set(names)
    assert "volt-L4" not in names and len(names) == 14  # L = 4 is the small preset: the main run
    with pytest.raises(ValueError, match="unknown runs"):
        paper.run_plan(plan, only=["evolt-L3"])


def _numbers(evolt24=0.70, volt24=0.66, evolt8=0.64, volt8=0.62, p2v8=0.60, p2v24=0.605,
             d_evolt=(0.2, 0.18, 0.17, 0.16), d_volt=(0.2, 0.12, 0.08, 0.05),
             depth_volt=(0.66, 0.66, 0.63, 0.60), depth_evolt=(0.69, 0.70, 0.70, 0.70)):
    iou = {"evolt": {8: evolt8, 24: evolt24}, "volt": {8: volt8, 24: volt24},
           "pix2vox_a": {8: p2v8, 24: p2v24}}
    return {"iou": iou, "fscore": {m: {v: x - 0.2 for v, x in d.items()} for m, d in iou.items()},
            "divergence": {"evolt": list(d_evolt), "volt": list(d_volt)},
            "params": {"evolt": {"paper": 29.6e6, "small": 2.0e6},
                       "pix2vox_a": {"paper": 114.2e6, "small": 1.4e6},
                       "pix2vox_pp_a": {"paper": 96.3e6, "small": 1.4e6}},
            "depth": {"volt": {L: {"iou": x} for L, x in zip((2, 4, 6, 8), depth_volt, strict=True)},
                      "evolt": {L: {"iou": x} for L, x in zip((2, 4, 6, 8), depth_evolt, strict=True)}},
            "noise": {"model": "evolt", "seeds": [0, 1], "iou": {8: [0.64, 0.635], 24: [0.70, 0.692]}}}


def test_verdicts_hold_on_numbers_that_show_the_claims():
    v = {c["claim"]: c for c in paper.verdicts(_numbers())}
    assert {k: c["verdict"] for k, c in v.items()} == {k: "holds" for k in ("C1", "C2", "C3", "C4", "C5")}
    assert v["C1"]["numbers"]["d_iou"] == pytest.approx(0.04)
    assert v["C1"]["numbers"]["noise"] == pytest.approx(0.008)  # max |ΔIoU| of the two seeds at ≥ 8 views


def test_verdicts_fail_on_numbers_that_contradict_them():
    s = _numbers(evolt24=0.60, volt24=0.66, evolt8=0.58, d_evolt=(0.2, 0.1, 0.05, 0.02),
                 d_volt=(0.2, 0.12, 0.08, 0.05), p2v24=0.65, depth_volt=(0.60, 0.62, 0.64, 0.66))
    s["params"]["evolt"]["paper"] = 80e6
    v = {c["claim"]: c["verdict"] for c in paper.verdicts(s)}
    assert v == {k: "does not hold" for k in ("C1", "C2", "C3", "C4", "C5")}
    within = {c["claim"]: c["verdict"] for c in paper.verdicts(_numbers(evolt24=0.665))}
    assert within["C1"] == "not shown (within noise)"  # Δ 0.005 < the measured noise 0.008
    assert paper.verdicts({})[0]["verdict"] == "not measured"


def test_c1_says_when_volt_sits_at_the_category_prior():
    s = _numbers(evolt24=0.40, volt24=0.19)
    assert "category mean shape" not in paper.verdicts(s)[0]["text"]
    s["priors"] = {"global": {"iou": 0.15}, "category": {"iou": 0.195}}
    c1 = paper.verdicts(s)[0]
    assert c1["verdict"] == "holds" and "at or below the category mean shape (0.195" in c1["text"]
    s["priors"]["global"]["iou"] = 0.188
    assert "VolT scores at the global mean shape (0.188" in paper.verdicts(s)[0]["text"]


def test_priors_on_a_dataset_with_one_shape_per_category(tmp_path):
    """Category A is always a 16³ corner cube, category B always a full 32³ grid: the category prior is
    exact (IoU 1); the global prior predicts one grid for both, so at its best threshold (val) it is
    either the cube (IoU 1 on A, 1/8 on B) or the full grid (1/8 on A, 1 on B): mean 0.5625 either way."""
    from volt3d.data.binvox import write_binvox
    from volt3d.data.r2n2 import voxel_path
    from volt3d.paper.priors import prior_baselines

    cube = np.zeros((32, 32, 32), bool)
    cube[:16, :16, :16] = True
    shapes = {"00000001": cube, "00000002": np.ones((32, 32, 32), bool)}
    split = []
    for tax, grid in shapes.items():
        e = {"taxonomy_id": tax, "taxonomy_name": f"c{tax[-1]}", "train": [], "val": [], "test": []}
        for k, part in enumerate(["train"] * 3 + ["val", "test"]):
            e[part].append(f"m{k}")
            path = voxel_path(tmp_path, tax, f"m{k}")
            path.parent.mkdir(parents=True, exist_ok=True)
            write_binvox(path, grid)
        split.append(e)
    (tmp_path / "ShapeNet.json").write_text(json.dumps(split))
    p = prior_baselines(tmp_path)
    assert p["category"]["iou"] == 1.0 and p["category"]["per_category"] == {"00000001": 1.0, "00000002": 1.0}
    assert p["global"]["iou"] == pytest.approx((1 + 1 / 8) / 2)


def test_priors_scored_on_another_root(tmp_path):
    """eval_root: the means and threshold come from data_root, the test objects from eval_root. Category A
    is a 16³ corner cube in data_root and a full grid in eval_root: the category prior scores 1/8 there."""
    from volt3d.data.binvox import write_binvox
    from volt3d.data.r2n2 import voxel_path
    from volt3d.paper.priors import prior_baselines

    cube = np.zeros((32, 32, 32), bool)
    cube[:16, :16, :16] = True
    for root, grid, parts in ((tmp_path / "proc", cube, ["train"] * 3 + ["val", "test"]),
                              (tmp_path / "real", np.ones((32, 32, 32), bool), ["test"])):
        e = {"taxonomy_id": "00000001", "taxonomy_name": "a", "train": [], "val": [], "test": []}
        for k, part in enumerate(parts):
            e[part].append(f"m{k}")
            path = voxel_path(root, "00000001", f"m{k}")
            path.parent.mkdir(parents=True, exist_ok=True)
            write_binvox(path, grid)
        (root / "ShapeNet.json").write_text(json.dumps([e]))
    assert prior_baselines(tmp_path / "proc")["category"]["iou"] == 1.0
    p = prior_baselines(tmp_path / "proc", eval_root=tmp_path / "real")
    assert p["category"]["iou"] == pytest.approx(1 / 8) and p["global"]["iou"] == pytest.approx(1 / 8)


def test_budget_sets_the_same_steps_for_every_run_within_the_budget(tmp_path):
    small, big = paper.paper_plan(budget_minutes=60), paper.paper_plan(budget_minutes=360)
    assert small.steps < big.steps and big.steps % 50 == 0 and paper.PaperPlan().steps == big.steps
    assert sum(paper.estimate(big).values()) <= 360 * 60
    over = paper.estimate(big, steps=big.steps + 50)
    assert sum(over.values()) > 360 * 60  # the most steps that fit
    cfgs = [paper.run_config(big, r) for r in paper.plan_runs(big)]
    assert {c.max_steps for c in cfgs} == {big.steps} and {c.lr for c in cfgs} == {big.recipe["lr"]}
    assert {tuple(c.n_views_range) for c in cfgs} == {(1, 24)} and {c.seed for c in cfgs} == {0, 1}
    assert {c.split_file for c in cfgs} == {str(big.split_file)}  # 20 scored test objects per category


def test_reference_numbers_are_the_papers():
    t2, t3 = paper.paper_table2(), paper.paper_table3()
    assert len(t2) == 14 and t2["overall"]["evolt"] == (0.738, 0.497)
    assert t2["03001627"]["volt"] == (0.645, 0.339)  # chair
    assert t3["iou"]["evolt"][8] == 0.698 and t3["fscore"]["pix2vox_pp_a"][4] == 0.457
    assert 24 not in t3["iou"]["r2n2"] and t3["iou"]["attsets"][24] == 0.694


def test_dataset_checksum_covers_names_and_bytes(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.txt").write_bytes(b"123")
    first = paper.dataset_checksum(tmp_path)
    assert paper.dataset_checksum(tmp_path) == first
    (tmp_path / "a" / "x.txt").write_bytes(b"124")
    second = paper.dataset_checksum(tmp_path)
    (tmp_path / "a" / "x.txt").rename(tmp_path / "a" / "y.txt")
    assert len({first, second, paper.dataset_checksum(tmp_path)}) == 3


def test_cli_dry_run_and_help(capsys):
    assert main(["paper", "--dry-run", "--budget-minutes", "90"]) == 0
    out = capsys.readouterr().out
    assert "14 runs of" in out and "train pix2vox_pp_a" in out and "eval evolt-seed1" in out
    with pytest.raises(SystemExit):
        main(["paper", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())  # argparse wraps to the terminal width
    assert "--budget-minutes" in help_text
    plan = paper.PaperPlan()  # the defaults the help names
    assert f"default {plan.data_root};" in help_text and f"default {plan.per_category}," in help_text
    assert f"default {plan.budget_minutes:g}: {plan.steps:,} steps" in help_text


def test_ranking_per_pair_against_the_noise():
    s = _numbers()  # noise 0.008
    s["iou"].update({"volt_plus": {24: 0.69}, "pix2vox_pp_a": {24: 0.665}})
    got = {(r["a"], r["b"]): r for r in paper.ranking(s)}
    assert got[("evolt", "volt_plus")]["verdict"] == "reproduced"  # +0.010 > 0.008
    assert got[("volt_plus", "volt")]["verdict"] == "reproduced" and got[("volt_plus", "volt")]["views"] == 24
    assert got[("volt", "pix2vox_pp_a")]["verdict"] == "reproduced"  # -0.005: within ±0.008, as "≈" asks
    assert got[("pix2vox_pp_a", "pix2vox_a")]["verdict"] == "reproduced"
    assert got[("evolt", "volt_plus")]["paper_d"] == pytest.approx(0.738 - 0.716)
    s["iou"]["volt_plus"][24] = 0.702
    s["iou"]["pix2vox_pp_a"][24] = 0.58  # 0.025 below Pix2Vox-A
    got = {(r["a"], r["b"]): r["verdict"] for r in paper.ranking(s)}
    assert got[("evolt", "volt_plus")] == "within noise" and got[("volt", "pix2vox_pp_a")] == "not reproduced"
    assert got[("pix2vox_pp_a", "pix2vox_a")] == "reversed"
    del s["iou"]["volt_plus"]
    assert paper.ranking(s)[0]["verdict"] == "not measured" and paper.ranking(s)[0]["d"] is None


def test_changes_name_both_verdicts_and_what_moved():
    before = _numbers(volt24=0.20, evolt24=0.42)
    before.update(priors={"global": {"iou": 0.19}, "category": {"iou": 0.43}},
                  plan={"steps": 1000, "train": {"lr": 1e-3, "n_views_range": [1, 8]}},
                  dataset={"split": {"train": 728}})
    before["claims"] = paper.verdicts(before)
    now = _numbers()
    now.update(priors={"global": {"iou": 0.19}, "category": {"iou": 0.40}},
               plan={"steps": 2000, "train": {"lr": 3e-4, "n_views_range": [1, 24]}},
               dataset={"split": {"train": 13000}})
    now["claims"] = paper.verdicts(now)
    c = {x["claim"]: x for x in paper.changes(now, before)}
    assert list(c) == ["C1", "C2", "C3", "C4", "C5"]
    assert c["C1"]["before"] == c["C1"]["now"] == "holds" and not c["C1"]["changed"]
    assert "VolT was at the global mean shape (0.200" in c["C1"]["text"]
    assert "now above the category mean shape (0.660 against 0.400)" in c["C1"]["text"]
    assert "Then 1000 steps on 728" in c["C1"]["text"] and "now 2000 steps on 13000" in c["C1"]["text"]
    assert "[1, 24]" in c["C3"]["text"] and "unchanged" in c["C4"]["text"]
    assert paper.changes(now, None) == []


def test_c3_names_the_training_views():
    s = _numbers(evolt24=0.64, volt24=0.62)  # no gain from 8 to 24 views: not shown
    s["train_views"] = [1, 8]
    assert "Training used at most 8 views" in paper.verdicts(s)[2]["text"]
    s["train_views"] = [1, 24]
    assert "Training drew 1 to 24 views" in paper.verdicts(s)[2]["text"]


def test_plan_reads_a_shared_root_and_scores_a_fixed_test_subset(tmp_path):
    plan = paper.paper_plan(out=str(tmp_path / "runs"))
    assert plan.data == Path("data/procedural-13-v2") and plan.split_file == tmp_path / "runs" / "split.json"
    assert paper.plan_sizes(plan) == {"train": 13000, "val": 390, "test": 260}
    assert paper.estimate(plan)["data"] == paper.DATA_FOUND_S  # generation is outside the budget
    own = paper.paper_plan(out=str(tmp_path / "own"), data_root=None, subset=None, test_per_category=None,
                           per_category=80)
    assert own.data == tmp_path / "own" / "data" and paper.plan_sizes(own) == paper.split_sizes(80)
    assert paper.estimate(own)["data"] > paper.DATA_FOUND_S


def test_only_runs_in_the_order_given(quick, monkeypatch):
    plan, _ = quick
    order = []
    monkeypatch.setattr("volt3d.paper.runner.train_run", lambda plan, run, cap=None: order.append(run.name))
    monkeypatch.setattr("volt3d.paper.runner.evaluate_run", lambda plan, run, **kw: None)
    monkeypatch.setattr("volt3d.paper.runner.write_results", lambda *a, **kw: {})
    paper.run_plan(plan, only=["volt", "evolt"])  # train_run is called for finished runs too (it skips them)
    assert order == ["volt", "evolt"]
    paper.run_plan(plan, only=[])  # --report: nothing trained, the report written
    assert order == ["volt", "evolt"]


def test_document_says_which_runs_are_not_finished(quick, monkeypatch, tmp_path):
    plan, summary = quick
    ev = plan.run_dir("volt") / "eval" / "results.json"
    ev.rename(tmp_path / "volt-results.json")
    monkeypatch.setattr("volt3d.paper.runner.figures", lambda *args: [])
    partial = dataclasses.replace(plan, results=str(tmp_path / "res"), doc=str(tmp_path / "doc.md"))
    try:
        s = paper.write_results(partial, paper.plan_runs(partial), summary["dataset"])
    finally:
        (tmp_path / "volt-results.json").rename(ev)
    doc = Path(partial.doc).read_text()
    assert s["missing"] == ["volt"] and "**In progress: 1 of 2 runs finished** (not yet: volt)" in doc
    assert {c["claim"]: c["verdict"] for c in s["claims"]}["C1"] == "not measured"


def _fresh_machine(plan, tmp_path):
    """The plan as a fresh clone sees it: the committed results (with their run records), no run
    directories and no work log."""
    import shutil

    res = tmp_path / "results"
    shutil.copytree(plan.results, res)
    out, doc = str(tmp_path / "runs"), str(tmp_path / "doc.md")
    return dataclasses.replace(plan, out=out, results=str(res), doc=doc)


def test_records_let_a_fresh_machine_skip_and_report_finished_runs(quick, monkeypatch, tmp_path):
    plan, summary = quick
    for run in paper.plan_runs(plan):  # the records the run saved: its marker, metrics and evaluations
        rec = Path(plan.results) / "runs" / run.name
        for f in ("paper-train.json", "metrics.jsonl", "eval/results.json", "real/results.json"):
            assert (rec / f).read_bytes() == (plan.run_dir(run.name) / f).read_bytes(), (run.name, f)
        origin = json.loads((rec / "record.json").read_text())
        assert origin["data_sha256"] == summary["dataset"]["sha256"] and len(origin["commit"]) >= 7
    fresh = _fresh_machine(plan, tmp_path)

    def refuse(*args, **kwargs):
        raise AssertionError("a recorded run was trained or evaluated again")

    monkeypatch.setattr("volt3d.engine.train", refuse)
    monkeypatch.setattr("volt3d.evaluation.evaluate", refuse)
    again = paper.run_plan(fresh)
    assert again["iou"] == summary["iou"] and again["real"] == summary["real"] and again["missing"] == []
    assert again["divergence"] == summary["divergence"]  # from the recorded analysis, no model here
    assert again["timing"]["stages_s"]["train volt"] == summary["timing"]["stages_s"]["train volt"]
    assert not any(fresh.run_dir(r.name).joinpath("checkpoints").exists() for r in paper.plan_runs(fresh))
    # no model on this machine: the figures that need one are the ones made where the runs trained
    assert "qualitative.png" in again["figures"]
    assert not any(f.startswith("qualitative-") for f in again["figures"])
    doc = Path(fresh.doc).read_text()
    assert f"commit {summary['environment']['commit'][:7]}" in doc  # the runs table names where each ran


def test_records_on_other_data_bytes_are_refused(quick, tmp_path):
    plan, _ = quick
    fresh = _fresh_machine(plan, tmp_path)
    origin = Path(fresh.results) / "runs" / "volt" / "record.json"
    o = json.loads(origin.read_text())
    origin.write_text(json.dumps({**o, "data_sha256": "0" * 64}))
    with pytest.raises(ValueError, match=r"volt.*recorded on data sha256 000000000000… but"):
        paper.run_plan(fresh, only=[])
    assert not (Path(fresh.out) / "volt" / "eval").exists()  # nothing restored from a refused record


def test_figures_draw_only_the_models_on_this_machine(quick, tmp_path):
    plan, summary = quick
    fresh = _fresh_machine(plan, tmp_path)
    import shutil

    # evolt's run directory is here with its checkpoint; volt's is restored from its record only
    shutil.copytree(plan.run_dir("evolt"), fresh.run_dir("evolt"))
    s = paper.run_plan(fresh, only=[])
    assert "qualitative-evolt.png" in s["figures"] and "qualitative.png" in s["figures"]
    assert (Path(fresh.results) / "qualitative-evolt.png").is_file() and "sim2real-evolt.png" in s["figures"]


def test_restore_script_rebuilds_records_from_a_summary(quick, tmp_path):
    from scripts import experiment

    plan, summary = quick
    mod = experiment("restore_paper_records")
    saved = json.loads((Path(plan.results) / "paper.json").read_text())
    built = mod.build(saved, "paper.json at abc1234")
    assert set(built) == {"volt", "evolt"}
    ev = built["volt"]["eval/results.json"]
    assert {int(v): x["iou"] for v, x in ev["per_view"].items()} == summary["iou"]["volt"]
    assert ev["per_view"]["3"]["per_category"] == saved["per_category"]["volt"]
    assert built["evolt"]["paper-train.json"] == saved["training"]["evolt"]
    steps = [r["step"] for r in built["evolt"]["metrics.jsonl"]]
    assert steps == sorted(map(int, saved["val_curves"]["evolt"]))


def test_cli_time_cap_zero_means_no_cap(monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr(paper, "run_plan", lambda plan, only=None, command="": seen.append((plan, command)))
    out = str(tmp_path / "runs")
    assert main(["paper", "--out", out, "--report", "--time-cap", "0"]) == 0
    assert main(["paper", "--out", out, "--report"]) == 0
    assert main(["paper", "--out", out, "--report", "--time-cap", "3"]) == 0
    assert [p.time_cap for p, _ in seen] == [None, paper.PaperPlan.time_cap, 3.0]
    assert "--time-cap 0.0" in seen[0][1] and "--time-cap" not in seen[1][1]


def test_tree_modified_does_not_count_the_files_the_plan_writes(tmp_path):
    """A resumed plan finds its own results changed by its earlier stages: that is not a modified tree."""
    top = tmp_path
    own = (top / "results" / "paper", top / "docs" / "paper-results.md")
    mine = [" M results/paper/tables.md", "M  docs/paper-results.md",
            "R  results/paper/a.png -> results/paper/b.png"]
    assert not paper.changed_outside(mine, top, own)
    assert paper.changed_outside([*mine, " M src/volt3d/engine.py"], top, own)
    assert paper.changed_outside([" M docs/paper-results-v1.md"], top, own)  # a neighbour, not the file
    assert not paper.changed_outside([], top, own)
    env = paper.environment("volt3d paper", own=own)
    assert isinstance(env["tree_modified"], bool) and env["command"] == "volt3d paper"


def test_previous_results_on_other_bytes_are_named_and_not_compared():
    s = {"training": {"volt": {"stopped": "time_budget", "steps": 900, "steps_planned": 1000}},
         "dataset": {"sha256": "b" * 64}, "views": [1, 24], "iou": {"volt": {1: 0.30, 24: 0.55}},
         "noise_tolerance": {"value": 0.01}}
    same = {"dataset": {"sha256": "b" * 64}, "iou": {"volt": {"24": 0.50}}}
    notes = paper.compare_previous(s, same)
    assert "stopped by its time cap at step 900 of 1000" in notes[0]
    assert "moved by at most 0.050" in notes[1] and "beyond the noise" in notes[1]
    other = paper.compare_previous(s, {**same, "dataset": {"sha256": "a" * 64}})
    assert len(other) == 2 and "aaaaaaaaaaaa… vs bbbbbbbbbbbb…" in other[1]
    assert "not reported" in other[1] and not any("moved by" in n for n in other)


def test_measure_costs_trains_in_fp32_where_bf16_is_emulated(monkeypatch):
    """Emulated bf16 is many times slower than the fp32 the engine falls back to: the cost measured there
    must be that of fp32, as training runs it."""
    import torch

    import volt3d.fast

    seen = []
    autocast = torch.autocast

    def spy(*args, enabled=True, **kwargs):
        seen.append(enabled)
        return autocast(*args, enabled=enabled, **kwargs)

    monkeypatch.setattr(torch, "autocast", spy)
    monkeypatch.setattr(volt3d.fast, "bf16_supported", lambda device="cpu": False)
    costs = paper.measure_costs(("evolt",), views=(1, 2), repeats=1)
    assert seen and not any(seen)
    assert 0 < costs["evolt"]["train_cpu_s"] < 60 and 0 < costs["evolt"]["infer_cpu_s"] < 5
    seen.clear()
    paper.measure_costs(("evolt",), views=(1, 2), repeats=1, bf16=True)
    assert seen and all(seen)


def test_the_document_says_why_a_system_did_not_beat_the_category_prior():
    """A system at or below the category prior gets a sentence from its records: how it stopped, whether
    its val IoU was still rising beyond the noise, how it compared with the systems that beat the prior at
    the same step, and a threshold at the grid's edge; a system above the prior gets none."""
    from volt3d.paper.tables import _against_priors

    def summary(p2v_curve, stopped):
        return {"priors": {"category": {"iou": 0.406}, "global": {"iou": 0.194}},
                "iou": {"volt": {24: 0.557}, "pix2vox_a": {24: 0.380}},
                "fscore": {"volt": {24: 0.25}, "pix2vox_a": {24: 0.10}},
                "val_curves": {"volt": {812: 0.452, 1624: 0.523}, "attsets": {812: 0.514},
                               "pix2vox_a": p2v_curve},
                "training": {"pix2vox_a": {"steps": 1404, "steps_planned": 2000, "stopped": stopped,
                                           "train_s": 5082.0}},
                "thresholds": {"pix2vox_a": 0.5, "volt": 0.4},
                "noise": {"model": "evolt", "seeds": [0, 1], "iou": {24: [0.542, 0.533]}, "fscore": {}}}

    text = _against_priors(summary({812: 0.337, 1404: 0.362}, "time_budget"), ["volt", "pix2vox_a"], 24)
    why = text.split("Why a system did not beat the category prior")[1]
    assert "- VolT:" not in why
    assert "stopped at its time cap after 1404 of 2000 steps (84.7 min of training)" in why
    assert "still rising" in why and "noise ±0.009" in why
    # only the systems above the prior are compared, and AttSets has no test IoU here
    assert "at step 812 it scored 0.337 on val where the systems that beat the prior scored 0.452," in why
    assert "grid's highest (0.5)" in why
    flat = _against_priors(summary({812: 0.360, 1404: 0.362}, "max_steps"), ["volt", "pix2vox_a"], 24)
    assert "was flat" in flat and "time cap" not in flat
    above = summary({812: 0.337, 1404: 0.362}, "max_steps")
    above["iou"]["pix2vox_a"][24] = 0.45
    assert "Why a system" not in _against_priors(above, ["volt", "pix2vox_a"], 24)


def _arm(model: str, seed: int, iou1: float, iou24: float) -> dict:
    scores = {"1": {"iou": iou1, "fscore": 0.3}, "24": {"iou": iou24, "fscore": 0.4}}
    return {"model": model, "seed": seed, "steps": 15000, "test": scores, "real": scores,
            "machine": {"cpu": "AMD EPYC", "cpu_family": "26"}}


def test_the_long_comparison_section_answers_c1_against_the_seed_spread(tmp_path):
    """docs/paper-results.md's section on the long comparison computes C1 from its record: EVolT − VolT
    against the largest spread of a model's two seeds, and each transformer against AttSets; with one
    seed each it does not judge, and without a record there is no section."""
    from volt3d.paper.document import long_training

    path = tmp_path / "long_compare.json"
    assert long_training(path, 2000) == ""
    priors = {"test": {"category": 0.40, "global": 0.19}, "real": {"category": 0.39, "global": 0.14}}
    arms = {"evolt": _arm("evolt", 0, 0.57, 0.70), "volt": _arm("volt", 0, 0.58, 0.72)}
    path.write_text(json.dumps({"steps": 15000, "arms": arms, "priors": priors}))
    text = long_training(path, 2000)
    assert "7.5 times this run's steps" in text and "| evolt | 0 | 15,000 | 0.570 | 0.700 |" in text
    assert "EVolT − VolT = -0.020 IoU" in text and "not judged (one seed each" in text
    assert "not measured yet (the AttSets arm" in text
    arms |= {"evolt-seed1": _arm("evolt", 1, 0.57, 0.704), "volt-seed1": _arm("volt", 1, 0.58, 0.716),
             "attsets": _arm("attsets", 0, 0.50, 0.65)}
    path.write_text(json.dumps({"steps": 15000, "arms": arms, "priors": priors}))
    text = long_training(path, 2000)
    assert "**C1 at 24 views**: EVolT − VolT = -0.016 IoU (means over 2 and 2 seeds; largest seed spread " \
           "0.004): reversed." in text
    assert "**C1 at 1 view**: EVolT − VolT = -0.010 IoU" in text and "reversed" in text
    assert "**evolt against AttSets**: +0.070 IoU at 1 view, +0.052 at 24 views." in text
    assert "AMD EPYC, family 26" in text and "0.400 / 0.190" in text
    arms["vtt-pooled"] = _arm("vtt", 0, 0.60, 0.66) | {"overrides": {"readout": "pooled"}}
    path.write_text(json.dumps({"steps": 15000, "arms": arms, "priors": priors}))
    text = long_training(path, 2000)  # a variant is its own line, not a seed of its model
    assert "**vtt-pooled** (vtt with readout=pooled) **against AttSets**: +0.100 IoU at 1 view, +0.010" \
        in text
    assert "**vtt against AttSets**" not in text and "**C1 at 24 views**: EVolT − VolT = -0.016" in text
