"""The recorded-track smoother: leaves clean tracks alone, brings noisy ones within the limits."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from trace_forecast.observe.smooth import SmootherConfig, smooth_tracks
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.commonroad.limits import limits_for
from trace_forecast.scenario.scenario import Limits
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world.model import WorldModel
from trace_forecast.world.traffic import recorded_world_config

DATA = Path(__file__).parent / "data" / "commonroad"
DT = 0.1
logging.getLogger("trace_forecast.scenario.commonroad").setLevel(logging.ERROR)


def _lim() -> Limits:
    d = limits_for("car", 4.5)
    return Limits(**{k: d[k] for k in Limits.__dataclass_fields__})


def _clean_tracks() -> np.ndarray:
    """Three 6 s car tracks: cruise, brake to a stop and wait, a lane change at 15 m/s."""
    T = 60
    ctl = np.zeros((3, T, 2))
    ctl[1, :30, 0] = -2.0  # 6 m/s -> 0 in 3 s, then standing
    ctl[2, 10:20, 1], ctl[2, 20:30, 1] = 0.004, -0.004
    init = np.array([[0.0, 0.0, 0.3, 10.0], [0.0, 5.0, 1.0, 6.0], [0.0, -5.0, 0.0, 15.0]])
    return rollout(init, ctl, DT, _lim())


def _judge(tracks: np.ndarray) -> np.ndarray:
    """Feasibility under the car limits, kinematics only (a built-in road map is not needed)."""
    from trace_forecast.world.kernels import CODES

    sc = load_commonroad(DATA / "USA_US101-4_1_T-1.xml", target_id=427, observer_id=442)
    v = WorldModel(sc, recorded_world_config()).check(tracks, t0_s=0.0)
    kin = {c for c in CODES if c.startswith("kin.")}
    return np.array([not (set(r) & kin) for r in v.reasons])


def test_a_clean_track_is_left_alone():
    clean = _clean_tracks()
    out = np.stack(smooth_tracks(list(clean), DT))
    d = np.hypot(*(out[..., :2] - clean[..., :2]).transpose(2, 0, 1))
    assert d.max() < 0.02  # [m]
    assert np.abs(np.angle(np.exp(1j * (out[..., 2] - clean[..., 2])))).max() < 0.01
    assert np.abs(out[..., 3] - clean[..., 3]).max() < 0.2  # [m/s], at the stop's corner
    assert _judge(clean).all() and _judge(out).all()
    # The stopped car does not spin on the spot.
    assert np.ptp(out[1, 35:, 2]) < 1e-3


def test_a_noisy_track_is_brought_within_the_limits():
    clean = _clean_tracks()
    rng = np.random.default_rng(7)
    noisy = clean.copy()
    noisy[..., :2] += rng.normal(0.0, 0.15, noisy[..., :2].shape)  # tracker noise [m]
    noisy[..., 2] += rng.normal(0.0, 0.1, noisy[..., 2].shape)  # orientation noise [rad]
    noisy[1, 40, 2] += 2.5  # an orientation outlier while standing
    noisy[..., 3] = np.abs(noisy[..., 3] + rng.normal(0.0, 1.0, noisy[..., 3].shape))
    assert not _judge(noisy).any()  # raw: every track breaks a kinematic limit
    out = np.stack(smooth_tracks(list(noisy), DT))
    assert _judge(out).all()
    err_raw = np.hypot(*(noisy[..., :2] - clean[..., :2]).transpose(2, 0, 1))
    err = np.hypot(*(out[..., :2] - clean[..., :2]).transpose(2, 0, 1))
    assert err.mean() < 0.6 * err_raw.mean()  # closer to the truth than the measurements
    moved = np.hypot(*(out[..., :2] - noisy[..., :2]).transpose(2, 0, 1))
    assert moved.max() < 1.0  # well under a metre
    assert np.abs(np.angle(np.exp(1j * (out[1, 35:, 2] - clean[1, 35:, 2])))).max() < 0.1
    # Standing, the car does not turn on the spot although its orientation readings scatter by
    # 0.1 rad (and one is 2.5 rad off): a heading changes only with distance travelled.
    assert np.ptp(out[1, 35:, 2]) < 0.01


def test_recorded_tracks_move_well_under_a_metre():
    for f in DATA.glob("*.xml"):
        rec = load_commonroad(f).recording
        moved = np.concatenate(
            [np.hypot(*(v.states[:, :2] - v.raw[:, :2]).T) for v in rec.vehicles]
        )
        assert np.percentile(moved, 99) < 0.6 and moved.max() < 1.0, f.name


def test_config_changes_the_result_and_short_tracks_pass_through():
    clean = _clean_tracks()
    noisy = clean + np.random.default_rng(1).normal(0, 0.1, clean.shape)
    a = smooth_tracks(list(noisy), DT)
    b = smooth_tracks(list(noisy), DT, SmootherConfig(position_sigma_m=0.01))
    assert not np.allclose(a[0], b[0])
    one = np.array([[1.0, 2.0, 0.5, 3.0]])
    (same,) = smooth_tracks([one], DT)
    np.testing.assert_array_equal(same, one)
    assert smooth_tracks([], DT) == []


@pytest.mark.parametrize("n", [2, 3])
def test_tracks_of_different_lengths_together(n):
    clean = _clean_tracks()
    tracks = [clean[0, :n], clean[1], clean[2, :25]]
    out = smooth_tracks(tracks, DT)
    assert [len(t) for t in out] == [n, 60 + 1, 25]
    # Padding the short tracks does not change the long one.
    (alone,) = smooth_tracks([clean[1]], DT)
    np.testing.assert_allclose(out[1], alone, atol=1e-9)
