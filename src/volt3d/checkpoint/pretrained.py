"""Where a checkpoint is: the models shipped inside the package (by name, docs/pretrained.md), checkpoint
directories, ``.safetensors``/``.pth`` files and run directories; and the data a shipped model was trained
on (:func:`shipped_data`)."""

from __future__ import annotations

from pathlib import Path

from volt3d.checkpoint.integrity import META, WEIGHTS

# Models shipped inside the package, loaded by name wherever a checkpoint is taken (docs/pretrained.md).
PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "pretrained"
PRETRAINED = ("evolt-small", "evolt-small-photo", "evolt-small-wise", "vtt-r2n2-small", "vtt-r2n2-conv-small",
              "vtt-r2n2-conv-1v-small")


def pretrained_name(path: str | Path) -> str | None:
    """The shipped model that ``path`` names (``"evolt-small"``), unless a file or directory of that name
    exists here, which is then what is meant; else None."""
    text = str(path)
    return text if text in PRETRAINED and not Path(text).exists() else None


def resolve(path: str | Path) -> tuple[Path, Path]:
    """``(weights file, meta file)`` of a shipped model's name (:data:`PRETRAINED`), a checkpoint directory
    (or its ``model.safetensors`` or ``meta.json``), ``.safetensors``/``.pth`` file or run directory;
    ``FileNotFoundError`` saying what the path is and what was looked for."""
    name = pretrained_name(path)
    if name is not None:
        weights = PRETRAINED_DIR / f"{name}.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"the pretrained model {name!r} is not in this installation "
                                    f"({weights} is missing): reinstall volt3d with its package data")
        return weights, weights.with_suffix(".json")
    path = Path(path)
    if path.is_file() and (path.name == META or (path.name == WEIGHTS and (path.parent / META).is_file())):
        path = path.parent  # a file of a checkpoint directory: the directory is meant
    candidates = [path, path.with_name(path.name + ".old"), path / "checkpoints" / "best",
                  path / "checkpoints" / "last"]
    for p in candidates:
        if (p / WEIGHTS).is_file() and (p / META).is_file():
            return p / WEIGHTS, p / META
    if path.is_file() and path.suffix in (".safetensors", ".pth", ".pt"):
        return path, path.with_suffix(".json")
    expected = (f"expected a directory with {WEIGHTS} and {META}, a run directory with checkpoints/best, a "
                f".safetensors file with a .json beside it, or the name of a shipped model "
                f"({', '.join(PRETRAINED)})")
    if not path.exists():
        found = "does not exist"
    elif path.is_file():
        found = f"is a {path.suffix or 'file without extension'} file, not a checkpoint"
    else:
        held = [n for n in (WEIGHTS, META) if (path / n).is_file()]
        found = (f"the directory holds {held[0]} but not {({WEIGHTS, META} - set(held)).pop()}" if held else
                 f"the directory holds neither {WEIGHTS} + {META} nor checkpoints/best")
    raise FileNotFoundError(f"no checkpoint at {path}: {found}; {expected}")


def shipped_data(name: str = "evolt-small"):
    """(objects per category, seed, generator) of the set whose split the shipped model ``name`` was
    trained and chosen on (its meta's ``pretrained.data``; docs/pretrained.md): the test split of that
    set is what the model never saw."""
    from volt3d.checkpoint.load import load_meta
    from volt3d.data.procedural.generate import GeneratorConfig

    data = load_meta(name)["pretrained"]["data"]
    return data["per_category"], data["seed"], GeneratorConfig(**data["generator"])
