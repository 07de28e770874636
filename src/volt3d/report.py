"""Results tables in the shape of the paper's Tables 2 and 3, and a self-contained run report.

:func:`results_tables` turns evaluation results (the JSON ``volt3d evaluate`` writes) into
Markdown; :func:`write_report` collects, for one or more run directories, those tables, the
figures of ``volt3d analyze`` (``RUN/analysis/*.png``), the training curves from
``metrics.jsonl``, the resolved config and the commands that produced them, into ``report.md``
and ``report.html`` (images embedded as base64, no external CSS or JS).

An evaluation result::

    {"model": {"name", "preset", "overrides"}, "checkpoint", "threshold", "threshold_source": "val",
     "thresholds": [...], "val_iou": {"0.3": ...},
     "per_view": {"24": {"n", "iou", "iou_class_mean", "iou_max_over_thresholds", "fscore",
                         "per_category": {taxonomy_id: {"name", "n", "iou", "fscore"}}}}}
"""

from __future__ import annotations

import base64
import functools
import html
import json
import os
from pathlib import Path
from typing import Any

from volt3d.fileio import check_output_dir, check_path


def _spelling(name: str) -> str:
    # One spelling of a model's name: lower case, "+" as "p", letters and digits only ("Pix2Vox++/A",
    # "pix2vox_pp_a" -> "pix2voxppa").
    return "".join(c for c in name.lower().replace("+", "p") if c.isalnum())


@functools.cache
def _paper_names() -> dict[str, str]:
    """Every spelling of a registered model's name or paper name -> its paper name."""
    from volt3d.models import display_name, list_models  # imports torch: only when a name is shown

    names = {name: display_name(name) for name in list_models()}
    return {**{_spelling(shown): shown for shown in names.values()},
            **{_spelling(name): shown for name, shown in names.items()}}


def display_name(spec: dict) -> str:
    """The paper's name for a model spec ``{"name", "preset"}``, e.g. ``EVolT (small)``; a name the
    registry does not know, in any spelling, is shown as it is."""
    raw = str(spec.get("name", "?"))
    key, names = _spelling(raw), _paper_names()
    name = names.get(key, names.get(key.replace("plus", "p"), raw))
    return f"{name} ({spec['preset']})" if spec.get("preset") else name


def _as_models(results: dict) -> dict[str, dict]:
    """``{label: evaluation}`` from one evaluation or a mapping of labels to evaluations."""
    if "per_view" in results:
        return {display_name(results.get("model", {})): results}
    bad = [k for k, v in results.items() if not isinstance(v, dict) or "per_view" not in v]
    if bad or not results:
        raise ValueError(f"results_tables: expected an evaluation dict (with 'per_view') or a mapping of "
                         f"labels to them; entries {bad or '(none)'} have no 'per_view'")
    return dict(results)


def _fmt(x: Any) -> str:
    return "–" if x is None else f"{x:.3f}"


def _table(header: list[str], rows: list[list[Any]], groups: list[list[int]]) -> dict:
    """A table; in each row the best value of each column group is marked bold."""
    bold = set()
    for r, row in enumerate(rows):
        for cols in groups:
            vals = [round(row[c], 3) for c in cols if isinstance(row[c], float)]
            if len(cols) > 1 and vals:
                bold |= {(r, c) for c in cols if isinstance(row[c], float) and round(row[c], 3) == max(vals)}
    return {"header": header, "rows": rows, "bold": bold}


def _tables(results: dict) -> list[tuple[str, dict, str]]:
    models = _as_models(results)
    names = list(models)
    k = len(names)
    views = {lab: {int(v): r for v, r in ev["per_view"].items()} for lab, ev in models.items()}
    common = set.intersection(*(set(v) for v in views.values()))
    v24 = 24 if 24 in common else max(common or {max(max(v) for v in views.values())})
    cats: dict[str, str] = {}
    for lab in names:
        for tid, c in views[lab].get(v24, {}).get("per_category", {}).items():
            cats.setdefault(tid, c.get("name") or tid)
    rows = []
    for tid in sorted(cats, key=lambda t: cats[t]):
        cell = [views[lab].get(v24, {}).get("per_category", {}).get(tid, {}) for lab in names]
        rows.append([cats[tid], *[c.get("iou") for c in cell], *[c.get("fscore") for c in cell]])

    def overall(key):
        return [views[lab].get(v24, {}).get(key) for lab in names]

    def class_mean_f(lab):
        if views[lab].get(v24, {}).get("fscore_class_mean") is not None:
            return views[lab][v24]["fscore_class_mean"]
        cat = views[lab].get(v24, {}).get("per_category", {})
        f = [c["fscore"] for c in cat.values() if c.get("fscore") is not None]
        return sum(f) / len(f) if f else None

    rows.append(["**Overall** (sample-weighted)", *overall("iou"), *overall("fscore")])
    rows.append(["Overall (class mean)", *overall("iou_class_mean"), *[class_mean_f(lab) for lab in names]])
    rows.append(["IoU, max over thresholds on test (for comparison only)",
                 *overall("iou_max_over_thresholds"), *[None] * k])
    header = ["Category", *[f"IoU {n}" for n in names], *[f"F-Score@1% {n}" for n in names]]
    groups = [list(range(1, k + 1)), list(range(k + 1, 2 * k + 1))]
    def source(ev):
        src = ev.get("threshold_source", "?")
        return "chosen on val" if src == "val" else f"from {src}, not chosen on val"

    notes = "; ".join(f"{lab}: t = {ev.get('threshold')} {source(ev)}" for lab, ev in models.items())
    table2 = (f"Table 2: {v24}-view reconstruction, IoU and F-Score@1% per category",
              _table(header, rows, groups), f"Best of each row in bold. Voxel threshold {notes}.")
    all_views = sorted(set().union(*(set(v) for v in views.values())), reverse=True)
    rows3 = []
    for metric, key in (("F-Score@1%", "fscore"), ("IoU", "iou")):
        rows3.append([f"**{metric}**", *[""] * len(all_views)])
        rows3 += [[lab, *[views[lab].get(v, {}).get(key) for v in all_views]] for lab in names]
    t3 = _table(["Views", *map(str, all_views)], rows3, [])
    if k > 1:
        for c in range(1, len(all_views) + 1):
            for block in (range(1, k + 1), range(k + 2, 2 * k + 2)):
                vals = [round(rows3[r][c], 3) for r in block if rows3[r][c] is not None]
                t3["bold"] |= {(r, c) for r in block
                               if vals and rows3[r][c] is not None and round(rows3[r][c], 3) == max(vals)}
    table3 = ("Table 3: multi-view reconstruction, overall F-Score@1% and IoU per number of views", t3,
              "Sample-weighted means over the test set at each model's threshold (see Table 2); "
              "best per view count in bold.")
    return [table2, table3]


def _md_table(t: dict) -> str:
    def cell(r, c, x):
        s = x if isinstance(x, str) else _fmt(x)
        return f"**{s}**" if (r, c) in t["bold"] else s

    lines = ["| " + " | ".join(t["header"]) + " |", "|" + "---|" * len(t["header"])]
    lines += ["| " + " | ".join(cell(r, c, x) for c, x in enumerate(row)) + " |"
              for r, row in enumerate(t["rows"])]
    return "\n".join(lines)


def _html_table(t: dict) -> str:
    def cell(r, c, x):
        s = html.escape(x).replace("**", "") if isinstance(x, str) else _fmt(x)
        return f"<td><b>{s}</b></td>" if (r, c) in t["bold"] else f"<td>{s}</td>"

    head = "".join(f"<th>{html.escape(h)}</th>" for h in t["header"])
    body = "".join("<tr>" + "".join(cell(r, c, x) for c, x in enumerate(row)) + "</tr>"
                   for r, row in enumerate(t["rows"]))
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def results_tables(results: dict) -> str:
    """Markdown of Table 2 (per-category IoU and F-Score@1% at 24 views, or the largest view count
    every model has; one column per model) and Table 3 (overall F-Score and IoU per view count).

    ``results`` is one evaluation result or ``{label: evaluation}`` for several models. Overall rows
    are the sample-weighted mean (the paper's protocol) and the class mean; the max over thresholds
    on test is listed separately and labelled, since it peeks at the test set.
    """
    return "\n\n".join(f"### {title}\n\n{_md_table(t)}\n\n{note}" for title, t, note in _tables(results))


# ---- run directories ------------------------------------------------------------------------------

def find_evaluation(run_dir: str | os.PathLike) -> Path | None:
    """The newest evaluation JSON (a file with ``per_view``) in ``run_dir`` or one level below it."""
    run_dir = Path(run_dir)
    found = []
    for p in [*run_dir.glob("*.json"), *run_dir.glob("*/*.json")]:
        try:
            if p.stat().st_size < 50_000_000 and "per_view" in json.loads(p.read_text()):
                found.append(p)
        except (OSError, ValueError, TypeError):
            continue
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """Records of a ``metrics.jsonl`` (one JSON object a line; blank or torn last lines skipped)."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def _curves(records: list[dict], key: str) -> dict[str, tuple[list, list]]:
    """``{line label: (steps, values)}`` of ``key``; a dict value (val IoU per threshold) gives one
    line per entry."""
    lines: dict[str, tuple[list, list]] = {}
    for i, r in enumerate(records):
        v = r.get(key)
        items = v.items() if isinstance(v, dict) else [(key, v)]
        for name, x in items:
            if isinstance(x, int | float) and not isinstance(x, bool):
                lines.setdefault(str(name), ([], []))
                lines[str(name)][0].append(r.get("step", i))
                lines[str(name)][1].append(x)
    return lines


def plot_training_curves(records: list[dict], path: str | os.PathLike, title: str = "") -> Path | None:
    """Training loss and val IoU against step from ``metrics.jsonl`` records -> PNG (None if neither).

    ``val_iou`` may be a number or ``{threshold: IoU}`` (one line per threshold)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, works headless

    loss, val = _curves(records, "loss"), _curves(records, "val_iou")
    if not loss and not val:
        return None
    fig = Figure(figsize=(9, 3.2))
    axes = fig.subplots(1, 2)
    for ax, lines, name in ((axes[0], loss, "training loss"), (axes[1], val, "val IoU")):
        for lab, (x, y) in lines.items():
            ax.plot(x, y, marker="." if len(x) < 50 else None, label=f"t = {lab}" if lab != "loss" and
                    lab != "val_iou" else None)
        if len(lines) > 1:
            ax.legend(fontsize=7)
        ax.set_xlabel("step")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return Path(path)


def _run_name(run_dir: Path, taken: set[str]) -> str:
    name = run_dir.name or "run"
    while name in taken:
        name += "_"
    taken.add(name)
    return name


def _read_text(run_dir: Path, names: tuple[str, ...]) -> tuple[str, str] | None:
    for n in names:
        if (run_dir / n).is_file():
            return n, (run_dir / n).read_text()
    return None


# What a report shows of a run directory; one that holds none of it is not a run directory.
RUN_FILES = ("metrics.jsonl", "config.json", "config.yaml", "command.txt", "analysis", "eval")


def _check_run(run: Path) -> Path:
    """``run`` if it is a directory holding something a report shows; an error naming what it is else."""
    check_path(run, "directory", "report: run directory")
    if not any((run / n).exists() for n in RUN_FILES) and find_evaluation(run) is None:
        raise ValueError(f"report: {run} is not a run directory: it holds none of {', '.join(RUN_FILES)} nor "
                         "an evaluation JSON (what volt3d train, evaluate and analyze write there)")
    return run


def write_report(run_dirs: list[Path], out: Path) -> Path:
    """Write ``out/report.md`` and ``out/report.html`` (plus ``out/curves_<run>.png``) for the runs.

    Each run directory contributes its evaluation (see :func:`find_evaluation`) to the tables,
    ``analysis/*.png`` and ``analysis/analysis.json``, ``metrics.jsonl`` (curves), ``config.json`` or
    ``config.yaml`` and ``command.txt``. Missing pieces are skipped and listed; a run that is missing, not a
    directory or holds none of them (:data:`RUN_FILES`) is refused before anything is written. Returns
    the HTML path.
    """
    runs = [_check_run(Path(r)) for r in run_dirs]
    out = check_output_dir(out, "report: output directory")
    out.mkdir(parents=True, exist_ok=True)
    taken: set[str] = set()
    evaluations, labels = {}, set()
    md = ["# volt3d report", ""]
    body = ["<h1>volt3d report</h1>"]
    sections: list[tuple[str, list]] = []
    for run in runs:
        name = _run_name(run, taken)
        items: list[tuple[str, Any]] = []
        ev_path = find_evaluation(run)
        if ev_path is not None:
            ev = json.loads(ev_path.read_text())
            label = display_name(ev.get("model", {}))
            label = label if label not in labels else f"{label} [{name}]"
            labels.add(label)
            evaluations[label] = ev
            items.append(("text", f"Evaluation: `{ev_path.relative_to(run)}` "
                                  f"(checkpoint `{ev.get('checkpoint')}`)"))
        else:
            items.append(("text", "No evaluation JSON found (run `volt3d evaluate` first)."))
        if (run / "metrics.jsonl").is_file():
            png = plot_training_curves(read_metrics(run / "metrics.jsonl"), out / f"curves_{name}.png", name)
            if png is not None:
                items.append(("image", png))
        for png in sorted((run / "analysis").glob("*.png")):
            items.append(("image", png))
        aj = run / "analysis" / "analysis.json"
        if aj.is_file():
            items.append(("divergence", json.loads(aj.read_text())))
        for title, names in (("Command", ("command.txt",)), ("Config", ("config.yaml", "config.json"))):
            found = _read_text(run, names)
            items.append(("code", (f"{title} ({found[0]})", found[1])) if found
                         else ("text", f"No {title.lower()} file."))
        sections.append((f"Run `{name}` ({run})", items))
    if evaluations:
        for title, t, note in _tables(evaluations):
            md += [f"## {title}", "", _md_table(t), "", note, ""]
            body += [f"<h2>{html.escape(title)}</h2>", _html_table(t), f"<p>{html.escape(note)}</p>"]
    for title, items in sections:
        md += [f"## {title}", ""]
        body.append(f"<h2>{html.escape(title.replace('`', ''))}</h2>")
        for kind, x in items:
            if kind == "text":
                md += [x, ""]
                body.append(f"<p>{html.escape(x.replace('`', ''))}</p>")
            elif kind == "image":
                md += [f"![{x.stem}]({os.path.relpath(x, out)})", ""]
                data = base64.b64encode(x.read_bytes()).decode()
                body.append(f'<figure><img alt="{html.escape(x.stem)}" src="data:image/png;base64,{data}">'
                            f"<figcaption>{html.escape(x.name)}</figcaption></figure>")
            elif kind == "code":
                md += [f"**{x[0]}**", "", "```", x[1].rstrip(), "```", ""]
                body.append(f"<h3>{html.escape(x[0])}</h3><pre>{html.escape(x[1])}</pre>")
            elif kind == "divergence":
                t = _divergence_table(x)
                if t is not None:
                    md += ["View divergence D per encoder layer (mean ± std over objects):", "",
                           _md_table(t), ""]
                    body += ["<h3>View divergence D per encoder layer (mean ± std)</h3>", _html_table(t)]
    (out / "report.md").write_text("\n".join(md) + "\n")
    style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
             "text-align:right}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
             "pre{background:#f4f4f4;padding:1em;overflow-x:auto}")
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>volt3d report</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")
    (out / "report.html").write_text(page)
    return out / "report.html"


def _divergence_table(analysis: dict) -> dict | None:
    models = {k: v["divergence"] for k, v in analysis.get("models", {}).items() if v.get("divergence")}
    if not models:
        return None
    n_layers = max(len(d["mean"]) for d in models.values())
    rows = [[lab, *[f"{d['mean'][i]:.3g} ± {d['std'][i]:.2g}" if i < len(d["mean"]) else "–"
                    for i in range(n_layers)]] for lab, d in models.items()]
    return _table(["Model", *[f"layer {i + 1}" for i in range(n_layers)]], rows, [])
