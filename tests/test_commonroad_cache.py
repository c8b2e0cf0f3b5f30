"""The Γ* cache key of an imported file covers its recording: the other vehicles are moving agents
of the world model and the target's recording is the truth, and neither is in the spec."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trace_forecast.core import StateEstimate
from trace_forecast.evaluate._cache import _recording_hash, _spec_hash, config_hash
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.registry import make_scenario

PEACH = Path(__file__).parent / "data" / "commonroad" / "USA_Peach-4_8_T-1.xml"
EDITED = "<x>-3.077</x>"  # vehicle 512's state at step 1, in the middle of the map


def _copy(folder: Path, text: str) -> Path:
    folder.mkdir()
    p = folder / PEACH.name  # the same name: only the content differs
    p.write_text(text)
    return p


def test_editing_a_recorded_state_changes_the_key(tmp_path):
    text = PEACH.read_text()
    assert text.count(EDITED) == 1
    a = load_commonroad(_copy(tmp_path / "a", text), target_id=560)
    b = load_commonroad(_copy(tmp_path / "b", text.replace(EDITED, "<x>-3.377</x>")), target_id=560)
    c = load_commonroad(_copy(tmp_path / "c", text), target_id=560)
    assert a.recording.vehicle(512).raw[1, 0] != b.recording.vehicle(512).raw[1, 0]
    # The edit is invisible to the spec (the observer is the planning problem's ego), so a key
    # of the spec alone would hand b the Γ* enumerated among a's vehicles.
    assert a.spec.model_dump_json() == b.spec.model_dump_json()
    assert _spec_hash(a) != _spec_hash(b)
    s = a.recording.vehicle(560).states[10]
    est = StateEstimate(
        t_s=1.0, state=np.asarray(s), position_sigma_m=0.25, heading_sigma_rad=0.05,
        speed_sigma_mps=0.5,
    )  # fmt: skip
    assert config_hash(a, est) != config_hash(b, est)
    assert config_hash(a, est) == config_hash(c, est)  # same content elsewhere: same entry
    # Another target of the same file is another key, even where the spec were equal.
    other = load_commonroad(PEACH, target_id=564)
    assert _recording_hash(other) != _recording_hash(load_commonroad(PEACH, target_id=560))


def test_each_recording_gets_its_own_world_model(tmp_path):
    """groundtruth.default_world keeps one WorldModel per scenario identity: two files with the
    same spec but different recorded vehicles must not share one (its agents are the vehicles)."""
    from trace_forecast.evaluate.groundtruth import _is_standard_world, default_world

    text = PEACH.read_text()
    a = load_commonroad(_copy(tmp_path / "a", text), target_id=560)
    b = load_commonroad(_copy(tmp_path / "b", text.replace(EDITED, "<x>-3.377</x>")), target_id=560)
    wa, wb = default_world(a), default_world(b)
    assert wa is not wb
    assert wb.scenario.recording is b.recording
    assert _is_standard_world(wa, a) and not _is_standard_world(wa, b)


def test_built_in_keys_have_no_recording_part():
    """A scenario without a recording hashes its spec alone, as before (its cache entries stay)."""
    import hashlib

    sc = make_scenario("T1")
    assert _recording_hash(sc) is None
    assert _spec_hash(sc) == hashlib.sha256(sc.spec.model_dump_json().encode()).hexdigest()
