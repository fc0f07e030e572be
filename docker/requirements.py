"""Print the project's requirements from pyproject.toml, one per line.

    python3 docker/requirements.py [core] [build] [EXTRA ...]

``core`` is [project].dependencies, ``build`` is [build-system].requires, any other
name is that optional-dependencies extra (e.g. ``view``). Used by the Dockerfile
(install the dependencies before the source, so a code change does not reinstall
them) and by docker/wheelhouse.sh (download exactly those wheels).
"""

import sys
import tomllib
from pathlib import Path

here = Path(__file__).resolve().parent
pyproject = next(p for p in (here.parent / "pyproject.toml", here / "pyproject.toml", Path("pyproject.toml"))
                 if p.is_file())
meta = tomllib.loads(pyproject.read_text())
groups = sys.argv[1:] or ["core"]
for g in groups:
    if g == "core":
        reqs = meta["project"]["dependencies"]
    elif g == "build":
        reqs = meta["build-system"]["requires"]
    else:
        extras = meta["project"].get("optional-dependencies", {})
        if g not in extras:
            have = ", ".join(["core", "build", *extras])
            sys.exit(f"requirements.py: no extra {g!r} in {pyproject} (have: {have})")
        reqs = extras[g]
    print("\n".join(reqs))
