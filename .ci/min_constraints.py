"""Print pip constraints that pin every dependency of pyproject.toml (extras included) to its declared
minimum, for `make test-min`. torch is the exception: it stays at the build the Makefile pins (TORCH),
since an older torch would be a multi-GB CUDA download, and its floor is checked by the torch the
project is developed with."""

import re
import sys
from pathlib import Path

text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
project = text[text.index("[project]"):text.index("[project.scripts]")]  # dependencies and extras
torch = sys.argv[1] if len(sys.argv) > 1 else "torch==2.13.0"
seen = set()
for name, floor in re.findall(r'"([A-Za-z0-9_.\-]+)(?:\[[^\]]*\])?>=([0-9][^",;<]*)"', project):
    key = name.lower()
    if key in seen:
        continue
    seen.add(key)
    print(torch if key == "torch" else f"{name}=={floor}")
