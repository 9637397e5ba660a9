"""Safety, efficiency and comfort on hand-made episodes, the box test, and P_drive by hand.

Safety episode (dt 0.5 s, 6 steps): a 4 x 2 m ego drives along +x at 2 m/s (1 m per step). Beside it,
moving with it, car 1 at a lateral gap of 0.8 m (centre y = 2.8) and car 3 at 0.3 m (y = -2.3, never
observed: every live agent counts); a pedestrian far away. Car 4 comes head-on in the ego's lane:
its centre is 8.2 - 1.2 s metres ahead (closing at 2.4 m/s), so its rear is 1.4 m past the ego's
centre at step 4, inside the ego box shrunk by 0.5 m (front at 1.5 m): the collision.
"""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.data.episode_log import EpisodeLog, empty_table, typed
from wm_bench.errors import ValidationError
from wm_bench.metrics.driving import (FIXED_BOUNDS, P_DRIVE_METRICS, RATE_METRICS, driving_metrics, ego_box_hits,
                                      p_drive, p_drive_fixed, pooled_bounds)
from wm_bench.metrics.summary import summarize

DT = 0.5
CAR = (4.0, 2.0)


def make_log(frames: dict, steps: dict, **meta) -> EpisodeLog:
    n = len(frames["step"])
    cols = {"time": np.asarray(frames["step"]) * DT, "object_type": np.zeros(n), "heading": np.zeros(n),
            "vx": np.zeros(n), "vy": np.zeros(n), "length": np.full(n, CAR[0]), "width": np.full(n, CAR[1]),
            "observed": np.zeros(n, bool), "obs_rank": np.full(n, -1), **frames}
    k = len(steps["step"])
    st = {"time": np.asarray(steps["step"]) * DT, "cmd_speed": np.full(k, np.nan), "n_observed": np.zeros(k),
          "n_predicted": np.zeros(k), "predictor_calls": np.zeros(k), "predictor_s": np.zeros(k),
          "planner_s": np.zeros(k), "ego_heading": np.zeros(k), **steps}
    m = {"episode_id": "e0", "ego_id": 0, "frame_dt": DT, "end_reason": "collision", **meta}
    log = EpisodeLog(meta=m, frames=typed("frames", cols), predictions=empty_table("predictions"),
                     steps=typed("steps", st))
    log.validate()
    return log


def safety_log() -> EpisodeLog:
    rows = []  # (step, id, x, y, vx, length, width)
    for s in range(6):
        ex = float(s)
        rows.append((s, 0, ex, 0.0, 2.0, *CAR))
        rows.append((s, 1, ex, 2.8, 2.0, *CAR))
        rows.append((s, 2, ex, 30.0, 0.0, 0.5, 0.5))
        rows.append((s, 3, ex, -2.3, 2.0, *CAR))
        rows.append((s, 4, ex + 8.2 - 1.2 * s, 0.0, -0.4, *CAR))
    step, aid, x, y, vx, length, width = map(np.array, zip(*rows))
    frames = {"step": step, "agent_id": aid, "x": x, "y": y, "vx": vx, "length": length, "width": width,
              "is_ego": aid == 0, "observed": aid == 1, "obs_rank": np.where(aid == 1, 0, -1)}
    s = np.arange(6)
    # Reference path: the ego's own position (distance 0: skipped), then points 1.0 m away; the
    # sixth point (0.1 m away) is past the first five and must not count.
    ref_x = [np.array([e, e + 0.6, e + 1.2, e + 1.8, e + 2.4, e]) for e in s.astype(float)]
    ref_y = [np.array([0.0, 0.8, 0.8, 1.5, 2.0, 0.1])] * 6
    steps = {"step": s, "ego_x": s.astype(float), "ego_y": np.zeros(6), "ego_speed": np.full(6, 2.0),
             "ref_x": ref_x, "ref_y": ref_y}
    return make_log(frames, steps)


def test_safety_by_hand() -> None:
    m = driving_metrics(safety_log())
    # The collision at step 4 ends processing: steps 0..4.
    assert m["collision"] == 1.0 and m["collision_step"] == 4 and m["collision_count"] == 1
    assert m["processed_steps"] == 5 and m["processed_time_s"] == 2.5
    assert m["collision_rate"] == 1.0 and m["collision_rate_release"] == pytest.approx(1 / 5)
    # Near misses: cars 1 and 3 at every processed step (gaps 0.8, 0.3 < 1 m), car 4 at steps 3 and 4
    # (rear 2.6 and 1.4 m ahead of the centre, inside the grown front at 3 m).
    assert m["near_miss_count"] == 12 and m["near_miss_rate"] == pytest.approx(12 / 5)
    # Centre closer than 3 m: cars 1 (2.8) and 3 (2.3) only.
    assert m["near_distance_count"] == 10 and m["near_distance_rate"] == pytest.approx(2.0)
    # TTC (no reaction time): car 4 closes at 2.4 m/s and overlaps once its centre is < 4 m ahead:
    # first tau on the 0.5 s grid = 2.0, 1.5, 1.0, 0.5, 0 at steps 0..4; every step threatened, so
    # the mean over threatened steps and the release's sum / processed steps agree: 5 / 5.
    assert m["mean_min_ttc"] == pytest.approx(1.0) and m["mean_min_ttc_release"] == pytest.approx(1.0)
    assert m["min_ttc"] == 0.0 and m["ttc_threat_steps"] == 5 and m["ttc_step_rate"] == 1.0
    # TTR: the ego also moves 1 s ahead (2 m): 1.0, 0.5, 0, 0, 0 -> 1.5 / 5.
    assert m["mean_min_ttr"] == pytest.approx(0.3) and m["mean_min_ttr_release"] == pytest.approx(0.3)
    assert m["min_ttr"] == 0.0 and m["ttr_threat_steps"] == 5


def test_efficiency_by_hand() -> None:
    m = driving_metrics(safety_log())
    assert m["avg_speed"] == 2.0 and m["efficiency_time"] == 3.0
    assert m["distance_traveled"] == pytest.approx(5.0)
    assert m["tracking_error"] == pytest.approx(1.0)
    assert m["mean_jerk"] == 0.0 and m["acceleration"] == 0.0 and m["lateral_acceleration"] == 0.0


def test_no_collision_processes_every_step() -> None:
    log = safety_log()
    frames = log.frames[log.frames["agent_id"] != 4]
    m = driving_metrics(EpisodeLog(meta=log.meta, frames=frames, predictions=log.predictions, steps=log.steps))
    assert m["collision"] == 0.0 and m["collision_rate"] == 0.0 and m["collision_rate_release"] == 0.0
    assert m["processed_steps"] == 6 and np.isnan(m["collision_step"])
    assert m["near_miss_rate"] == pytest.approx(12 / 6)
    # No threat at any step: no TTC at all (NaN, left out of a summary), where the release's sum
    # adds 0 for every step and gives the safest episode the most dangerous-looking value, 0.
    assert np.isnan(m["mean_min_ttc"]) and np.isnan(m["min_ttc"]) and m["ttc_threat_steps"] == 0
    assert m["mean_min_ttc_release"] == 0.0 and m["ttc_step_rate"] == 0.0


def head_on_log(n_steps: int, rows_of_car: dict[int, float]) -> EpisodeLog:
    """The ego (4 x 2 m) along +x at 2 m/s (1 m per 0.5 s step) over `n_steps`; a car in its lane
    coming at -0.4 m/s (closing at 2.4 m/s), present at the steps of `rows_of_car` with its centre
    that many metres ahead of the ego's."""
    rows = [(s, 0, float(s), 2.0) for s in range(n_steps)]
    rows += [(s, 4, s + gap, -0.4) for s, gap in rows_of_car.items()]
    step, aid, x, vx = map(np.array, zip(*rows))
    frames = {"step": step, "agent_id": aid, "x": x, "y": np.zeros(len(rows)), "vx": vx, "is_ego": aid == 0}
    s = np.arange(n_steps)
    return make_log(frames, {"step": s, "ego_x": s.astype(float), "ego_y": np.zeros(n_steps),
                             "ego_speed": np.full(n_steps, 2.0)})


def collision_at(c: int) -> EpisodeLog:
    """A head-on collision at step c, which ends the episode: the car's centre is 3.4 + 1.2 (c - s) m
    ahead at step s, so its rear enters the ego box shrunk by 0.5 m (front 1.5 m ahead, collision
    below 3.5 m) first at step c (3.4 m; 4.6 m the step before)."""
    return head_on_log(c + 1, {s: 3.4 + 1.2 * (c - s) for s in range(c + 1)})


def test_early_and_late_collision_count_the_same() -> None:
    early, late = driving_metrics(collision_at(2)), driving_metrics(collision_at(8))
    assert early["collision_step"] == 2 and late["collision_step"] == 8
    # One collision each: the same per-episode value, whenever it happened.
    assert early["collision"] == late["collision"] == early["collision_rate"] == late["collision_rate"] == 1.0
    # The release's 1 / processed steps: 1 / 3 for the early one, 1 / 9 for the late one.
    assert early["collision_rate_release"] == pytest.approx(1 / 3)
    assert late["collision_rate_release"] == pytest.approx(1 / 9)
    assert early["processed_time_s"] == 1.5 and late["processed_time_s"] == 4.5
    assert early["distance_traveled"] == pytest.approx(2.0) and late["distance_traveled"] == pytest.approx(8.0)
    clean = driving_metrics(head_on_log(6, {}))
    assert clean["collision_rate"] == 0.0 and clean["distance_traveled"] == pytest.approx(5.0)
    s = summarize([early, late, clean], ["collision_rate", "collision_rate_release"], ratios=RATE_METRICS,
                  n_boot=200)
    # Mean over episodes: 2 episodes of 3 collided; the release's (1/3 + 1/9 + 0) / 3 = 4/27.
    assert s["collision_rate"]["mean"] == pytest.approx(2 / 3) and s["collision_rate"]["n"] == 3
    assert s["collision_rate_release"]["mean"] == pytest.approx(4 / 27)
    # Pooled: 2 collisions over 2 + 8 + 5 = 15 m = 0.015 km, and over 1.5 + 4.5 + 3 s = 9 s.
    assert s["collisions_per_km"]["mean"] == pytest.approx(2 / 0.015) and s["collisions_per_km"]["n"] == 3
    assert s["collisions_per_min"]["mean"] == pytest.approx(2 / 9 * 60)
    assert s["collisions_per_km"]["ci_lo"] <= s["collisions_per_km"]["mean"] <= s["collisions_per_km"]["ci_hi"]


def test_ttc_only_over_threatened_steps() -> None:
    # The car is there at steps 2 and 3 only, 6.2 and 5.0 m ahead (closing 2.4 m/s; same lane, boxes
    # overlap once the centres are < 4 m apart). TTC at step 2: 6.2 - 2.4 tau < 4 first at tau = 1.0
    # (3.8 m); at step 3: 5.0 -> tau = 0.5 (3.8 m). Steps 0, 1, 4, 5: no threat. No collision.
    m = driving_metrics(head_on_log(6, {2: 6.2, 3: 5.0}))
    assert m["collision"] == 0.0 and m["processed_steps"] == 6
    assert m["ttc_threat_steps"] == 2 and m["ttc_step_rate"] == pytest.approx(2 / 6)
    assert m["mean_min_ttc"] == pytest.approx((1.0 + 0.5) / 2) and m["min_ttc"] == 0.5
    # The release: the two values summed over all 6 processed steps (4 zeros added).
    assert m["mean_min_ttc_release"] == pytest.approx((1.0 + 0.5) / 6)
    # TTR (the ego 1 s = 2 m further): 4.2 - 2.4 tau < 4 at tau = 0.5; 3.0 at tau = 0.
    assert m["mean_min_ttr"] == pytest.approx(0.25) and m["min_ttr"] == 0.0 and m["ttr_threat_steps"] == 2
    assert m["mean_min_ttr_release"] == pytest.approx(0.5 / 6)
    # One more threatened step, far off (the car 9.0 m ahead at step 5: 9.0 - 2.4 tau < 4 at tau = 2.5):
    # the new mean is over the three threatened steps, the release's adds 2.5 to a sum over all six.
    far = driving_metrics(head_on_log(6, {2: 6.2, 3: 5.0, 5: 9.0}))
    assert far["mean_min_ttc"] == pytest.approx((1.0 + 0.5 + 2.5) / 3) and far["min_ttc"] == 0.5
    assert far["mean_min_ttc_release"] == pytest.approx(4.0 / 6)
    # A summary leaves the episode without threat out of the mean and counts it out of n.
    none = driving_metrics(head_on_log(6, {}))
    s = summarize([m, far, none], ["mean_min_ttc", "mean_min_ttc_release"], n_boot=200)
    assert s["mean_min_ttc"]["n"] == 2 and s["mean_min_ttc"]["mean"] == pytest.approx((0.75 + 4 / 3) / 2)
    rel = s["mean_min_ttc_release"]
    assert rel["n"] == 3 and rel["mean"] == pytest.approx((0.25 + 4 / 6) / 3)


def test_standing_ego_has_infinite_efficiency_time() -> None:
    log = head_on_log(4, {})
    still = EpisodeLog(meta=log.meta, frames=log.frames.assign(x=0.0),
                       predictions=log.predictions, steps=log.steps.assign(ego_x=0.0, ego_speed=0.0))
    m = driving_metrics(still)
    assert m["avg_speed"] == 0.0 and m["efficiency_time"] == np.inf
    s = summarize([m, driving_metrics(log)], ["efficiency_time"], n_boot=200)["efficiency_time"]
    # The moving ego (2 m/s): 6 / 2 = 3; the standing one is counted apart, not averaged in.
    assert s == {"mean": 3.0, "ci_lo": 3.0, "ci_hi": 3.0, "n": 1, "n_inf": 1, "n_neginf": 0}


def test_comfort_by_hand() -> None:
    # Straight: speeds 0, 1, 3, 6, 6 -> acc 2, 4, 6, 0 m/s^2 -> jerk |4|, |4|, |-12| / ... = 4, 4, 12.
    s = np.arange(5)
    frames = {"step": s, "agent_id": np.zeros(5), "x": np.zeros(5), "y": np.zeros(5), "is_ego": np.ones(5, bool)}
    speed = np.array([0.0, 1.0, 3.0, 6.0, 6.0])
    steps = {"step": s, "ego_x": np.zeros(5), "ego_y": np.zeros(5), "ego_speed": speed}
    m = driving_metrics(make_log(frames, steps))
    assert m["acceleration"] == pytest.approx(3.0)
    assert m["mean_jerk"] == pytest.approx(20 / 3)
    assert m["avg_speed"] == pytest.approx(16 / 5)
    assert np.isnan(m["tracking_error"])  # no reference path column
    # A 30 deg turn between steps 1 and 2: lateral = |diff(speed) sin(diff(h))| / dt = 2 * 0.5 / 0.5 at
    # that step, 0 at the other three.
    steps["ego_heading"] = np.array([0, 0, np.pi / 6, np.pi / 6, np.pi / 6])
    m = driving_metrics(make_log(frames, steps))
    assert m["lateral_acceleration"] == pytest.approx(0.5)


def test_box_hits_gaps_and_half_size() -> None:
    ego = (np.zeros(2), 0.0, *CAR)
    # Cars alongside at lateral gaps 0.8, 0.3, -0.3 (overlap) and -0.6, and one turned 90 deg ahead.
    xy = np.array([[0, 2.8], [0, -2.3], [0, 1.7], [0, 1.4], [2.8, 0]])
    h = np.array([0, 0, 0, 0, np.pi / 2])
    L, W = np.full(5, CAR[0]), np.full(5, CAR[1])
    np.testing.assert_array_equal(ego_box_hits(*ego, xy, h, L, W, grow=1.0), [1, 1, 1, 1, 1])
    # Shrunk by 0.5 m: an overlap of 0.3 m is not a collision, 0.6 m is; the turned car's side is
    # 0.2 m into the ego's front, inside the 0.5 m shrink.
    np.testing.assert_array_equal(ego_box_hits(*ego, xy, h, L, W, grow=-0.5), [0, 0, 0, 1, 0])
    np.testing.assert_array_equal(ego_box_hits(*ego, xy, h, L, W, grow=0.0), [0, 0, 1, 1, 1])
    # The release's half-size exo boxes: the 0.8 m gap becomes 1.3 m, no longer a near miss.
    np.testing.assert_array_equal(ego_box_hits(*ego, xy[:2], h[:2], L[:2] / 2, W[:2] / 2, grow=1.0), [0, 1])
    # Round joins: diagonal from the ego's corner (2, 1), a small box 0.9 m away is hit, 1.1 m is not.
    u = np.array([1, 1]) / np.sqrt(2)
    far = np.array([2, 1]) + np.outer([0.9 + 0.05, 1.1 + 0.05], u)  # 0.1 x 0.1 box, 0.05 m to its corner
    hits = ego_box_hits(*ego, far, np.full(2, np.pi / 4), np.full(2, 0.1), np.full(2, 0.1), grow=1.0)
    np.testing.assert_array_equal(hits, [1, 0])
    # NaN rows and no rows.
    assert not ego_box_hits(*ego, np.array([[np.nan, 0]]), [0.0], [4.0], [2.0], grow=1.0).any()
    assert ego_box_hits(*ego, np.zeros((0, 2)), [], [], [], grow=1.0).shape == (0,)


def values(near_miss: list, speed: list, jerk: list) -> dict[str, np.ndarray]:
    return {"near_miss_rate": np.array(near_miss), "avg_speed": np.array(speed), "mean_jerk": np.array(jerk)}


def test_p_drive_by_hand() -> None:
    a = values([0.0, 0.1], [2.0, 4.0], [1.0, 3.0])
    b = values([0.05, np.nan], [3.0, 3.0], [2.0, 2.0])
    bounds = pooled_bounds({"a": a, "b": b})
    assert bounds == {"near_miss_rate": (0.0, 0.1), "avg_speed": (2.0, 4.0), "mean_jerk": (1.0, 3.0)}
    # a0: safety 1, efficiency 0, comfort 1 -> 2/3; a1: 0, 1, 0 (up to the 1e-6) -> 1/3.
    np.testing.assert_allclose(p_drive(a, bounds), [2 / 3, 1 / 3], atol=1e-5)
    # b0: safety 0.5, efficiency 0.5, comfort 0.5; b1 has no near-miss value -> NaN.
    out = p_drive(b, bounds)
    assert out[0] == pytest.approx(0.5, abs=1e-5) and np.isnan(out[1])
    assert set(P_DRIVE_METRICS) == set(FIXED_BOUNDS)


def test_p_drive_fixed_clips() -> None:
    v = values([0.025, 0.2], [3.0, 9.0], [5.0, -1.0])
    # Episode 0: 0.5 each. Episode 1 beyond every bound: safety 0, efficiency 1, comfort 1.
    np.testing.assert_allclose(p_drive_fixed(v), [0.5, 2 / 3], atol=1e-5)
    # Unclipped, the out-of-range near-miss rate alone drags the score below 0: (-3 + 1.5 + 1.1) / 3.
    assert p_drive(v, FIXED_BOUNDS)[1] == pytest.approx(-0.4 / 3, abs=1e-4)


def test_no_ego_is_an_error() -> None:
    frames = {"step": np.arange(3), "agent_id": np.ones(3), "x": np.zeros(3), "y": np.zeros(3),
              "is_ego": np.zeros(3, bool)}
    steps = {"step": np.arange(3), "ego_x": np.zeros(3), "ego_y": np.zeros(3), "ego_speed": np.zeros(3)}
    with pytest.raises(ValidationError, match="is_ego"):
        driving_metrics(make_log(frames, steps))
