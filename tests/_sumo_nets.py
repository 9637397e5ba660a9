"""A small SUMO network built with netconvert: a four-arm junction with sidewalks, crossings and
walking areas (the elements OpenStreetMap conversions have), for tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

NODES = """<nodes>
  <node id="C" x="0" y="0" type="priority"/>
  <node id="N" x="0" y="80"/> <node id="S" x="0" y="-80"/> <node id="E" x="80" y="0"/> <node id="W" x="-80" y="0"/>
</nodes>"""
# 10 m/s: netconvert guesses crossings only over roads slower than 13.89 m/s
EDGES = "<edges>" + "".join(
    f'<edge id="{a}{b}" from="{a}" to="{b}" numLanes="1" speed="10.0"/>'
    for a, b in (("C", "N"), ("N", "C"), ("C", "S"), ("S", "C"), ("C", "E"), ("E", "C"), ("C", "W"), ("W", "C"))) + "</edges>"


def netconvert() -> str:
    exe = shutil.which("netconvert") or str(Path(sys.executable).parent / "netconvert")
    if not Path(exe).is_file():
        pytest.skip("netconvert not installed (pip install eclipse-sumo: it is in the dev extras)")
    return exe


def build_crossroads(folder: Path) -> Path:
    (folder / "n.nod.xml").write_text(NODES)
    (folder / "n.edg.xml").write_text(EDGES)
    out = folder / "crossroads.net.xml"
    subprocess.run([netconvert(), "-n", str(folder / "n.nod.xml"), "-e", str(folder / "n.edg.xml"),
                    "--sidewalks.guess", "true", "--crossings.guess", "true", "--walkingareas", "true",
                    "-o", str(out)], check=True, capture_output=True)
    return out
