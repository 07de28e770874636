"""Whether a run of the generator may write a root: a root that holds a dataset other than the one the
arguments write is refused, unless the call asks to replace it (``overwrite``, ``--overwrite``).

What the arguments write is known before any object is drawn: their ``ShapeNet.json`` (ids and splits
follow from the seed, the categories and the count) and their generator. A root holding that split (a
finished run of the same arguments) or no split yet (an interrupted one) is completed. A root holding
another split (fewer objects, other categories, another seed, a split made by hand) would be changed under
the runs that used it, so it is refused, naming what it lists. With ``overwrite`` the root becomes what a
fresh run writes: the objects that are the same bytes under the new arguments (same id, same generator)
stay, every other object folder and the split file are deleted first (:func:`clear_for`).
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

from volt3d.fileio import atomic_write_json

logger = logging.getLogger(__name__)

SPLIT_FILE = "ShapeNet.json"
OBJECT_DIRS = ("ShapeNetRendering", "ShapeNetVox32")
PARTS = ("train", "val", "test")


def describe_split(entries: list[dict]) -> str:
    """``12 objects of 2 categories (chair 6, table 6)``: what a split lists (its first four categories)."""
    counts = {e.get("taxonomy_name") or e.get("taxonomy_id"): sum(len(e.get(p) or []) for p in PARTS)
              for e in entries}
    shown = ", ".join(f"{k} {v}" for k, v in list(counts.items())[:4]) + (", ..." if len(counts) > 4 else "")
    n, k = sum(counts.values()), len(counts)
    return f"{n} object{'' if n == 1 else 's'} of {k} categor{'y' if k == 1 else 'ies'} ({shown})"


def other_split(root: Path, split: list[dict]) -> str | None:
    """What ``root``'s split file lists when it is not ``split`` (the one the arguments write), for a
    message; None when there is none or it is ``split``."""
    path = root / SPLIT_FILE
    if not path.is_file():
        return None
    try:
        found = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        return f"{path} is not a split file volt3d reads ({e})"
    if found == split:
        return None
    try:
        listed = describe_split(found)
    except (AttributeError, TypeError):
        listed = "a split volt3d does not read"
    return f"{path} lists {listed}; these arguments write {describe_split(split)}"


def claim_root(root: Path, split: list[dict], *, same_generator: bool, overwrite: bool,
               record: tuple[str, dict | None]) -> None:
    """Refuse ``root`` when it holds a split file other than ``split`` (FileExistsError naming what it
    lists), unless ``overwrite``: then clear it for ``split`` (:func:`clear_for`), keeping its objects only
    where they are of the asked generator (``same_generator``). ``record``: (file name, content) of the
    generator record, written where the root has none (a new root, or one whose record was cleared);
    content None for a generator that writes none (v1)."""
    name, content = record
    if overwrite:
        clear_for(root, split_objects(split) if same_generator else set(), () if same_generator else (name,))
    elif (why := other_split(root, split)) is not None:
        note = "" if (root / name).is_file() else (f"; there is no {name} beside it (a v1 dataset, or one "
                                                    "not made by volt3d data generate)")
        raise FileExistsError(
            f"{root} holds another dataset: {why}{note}; generate into another --out, rerun with the "
            "arguments that wrote it to complete it, or pass --overwrite (overwrite=True) to replace it "
            "(the objects the new split does not list are deleted)")
    if content is not None and not (root / name).is_file():
        atomic_write_json(root / name, content)


def split_objects(split: list[dict]) -> set[tuple[str, str]]:
    """(taxonomy id, model id) of every object ``split`` lists."""
    return {(e["taxonomy_id"], m) for e in split for p in PARTS for m in e[p]}


def clear_for(root: Path, keep: set[tuple[str, str]], also: tuple[str, ...] = ()) -> int:
    """Delete what a run replacing the dataset of ``root`` (``overwrite``) must not find: its split file,
    the files ``also`` (a generator.json of another generator), and every object folder under
    ShapeNetRendering/ and ShapeNetVox32/ but those of ``keep`` ((taxonomy id, model id): the same bytes
    under the new arguments). Other files stay. Returns the number of objects deleted."""
    for name in (SPLIT_FILE, *also):
        (root / name).unlink(missing_ok=True)
    removed = set()
    for sub in OBJECT_DIRS:
        for tax in sorted(p for p in (root / sub).glob("*") if p.is_dir()):
            for obj in sorted(p for p in tax.iterdir() if p.is_dir()):
                if (tax.name, obj.name) not in keep:
                    shutil.rmtree(obj)
                    removed.add((tax.name, obj.name))
            if not any(tax.iterdir()):
                tax.rmdir()
    logger.info(f"overwrite: deleted the split file of {root} and the {len(removed)} object(s) the new split "
                "does not list")
    return len(removed)
