"""Install what colcon would install besides the Python code, for a pip (editable) install.

colcon installs an ament_python package's ``data_files`` (the ament index marker,
``share/<package>/package.xml``, config files) and puts its console scripts in
``<prefix>/lib/<package>/`` (setup.cfg's ``script_dir``), which is where ``ros2 run`` looks.
``pip install -e .`` does neither: editable installs drop ``data_files`` and scripts go to
``<prefix>/bin/``. Run by ``make`` after pip, this script reads ``data_files`` and the console
scripts from setup.py itself (so setup.py stays the single list) and installs both into the
prefix, so that ``ament_index_python`` and ``ros2 run`` resolve the package exactly as in a
colcon install.
"""

from __future__ import annotations

import argparse
import runpy
import shutil
import stat
import sys
from pathlib import Path
from typing import Any
from unittest import mock


def read_setup(setup_py: Path) -> dict[str, Any]:
    """The keyword arguments setup.py passes to ``setuptools.setup``, without running setup."""
    captured: dict[str, Any] = {}
    with mock.patch("setuptools.setup", lambda **kwargs: captured.update(kwargs)):
        runpy.run_path(str(setup_py), run_name="__main__")
    return captured


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prefix", type=Path, default=Path(sys.prefix))
    parser.add_argument("--setup", type=Path, default=Path("setup.py"))
    args = parser.parse_args()

    root = args.setup.resolve().parent
    kwargs = read_setup(args.setup)
    package = kwargs["name"]

    copied = 0
    for dest, files in kwargs.get("data_files", []):
        (args.prefix / dest).mkdir(parents=True, exist_ok=True)
        for name in files:
            shutil.copyfile(root / name, args.prefix / dest / Path(name).name)
            copied += 1

    scripts = [
        entry.split("=")[0].strip()
        for entry in kwargs.get("entry_points", {}).get("console_scripts", [])
    ]
    lib = args.prefix / "lib" / package
    lib.mkdir(parents=True, exist_ok=True)
    for stale in lib.iterdir():
        if stale.is_file() and stale.name not in scripts:
            stale.unlink()
    for name in scripts:
        src = args.prefix / "bin" / name
        if not src.is_file():
            print(f"error: {src} is missing; run pip install -e . first", file=sys.stderr)
            return 1
        shutil.copyfile(src, lib / name)
        (lib / name).chmod((lib / name).stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    print(f"installed {copied} data files and {len(scripts)} executables ({', '.join(scripts)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
