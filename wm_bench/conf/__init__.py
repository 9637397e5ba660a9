"""The configuration files of every entry point, shipped inside the package (Hydra: ``pkg://wm_bench.conf``).

They travel with the package so that an installed wm_bench runs from any directory; nothing here
is code but this path.
"""

from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent
