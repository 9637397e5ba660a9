"""python -m wm_bench.closedloop.planning.profile: the simulated-step cost that profile=measured charges."""

from __future__ import annotations

import json

import numpy as np

from wm_bench.closedloop.planning.budget import load_profile
from wm_bench.closedloop.planning.profile import main


def test_profile_writes_what_the_measured_profile_reads(tmp_path, warm_sim) -> None:
    out = tmp_path / "closedloop.json"
    assert main(["--states", "2", "--calls", "40", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["states"] == 2 and all(0 < s < 1e-2 for s in res["samples_s"])
    assert np.isclose(res["sim_step_s"], np.median(res["samples_s"]))
    (tmp_path / "cv.json").write_text(json.dumps({"fit": {"a_ms": 0.02, "b_ms_per_row": 0.001}}))
    assert load_profile("measured", "cv", tmp_path).sim_step_s == res["sim_step_s"]
