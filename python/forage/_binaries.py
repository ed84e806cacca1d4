"""Where the forage binaries are: `$FORAGE_SIM` / `$FORAGE_TRAIN`, the repository's own
`target/release` (an editable install of `python/` sits beside it), or `PATH`."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

_REPO = Path(__file__).resolve().parent.parent.parent


def binary(name: str) -> str:
    """The path of `name` (`forage-sim`, `forage-train`); raises FileNotFoundError naming
    every place looked in."""
    variable = "FORAGE_" + name.split("-", 1)[1].upper()
    looked = []
    given = os.environ.get(variable)
    if given:
        if Path(given).is_file():
            return given
        looked.append(f"${variable}={given}")
    for profile in ("release", "debug"):
        built = _REPO / "target" / profile / name
        if built.is_file():
            return str(built)
        looked.append(str(built))
    found = shutil.which(name)
    if found:
        return found
    looked.append("PATH")
    raise FileNotFoundError(
        f"{name} not found (looked in {', '.join(looked)}): build it with "
        f"`cargo build --release` or set ${variable}"
    )
