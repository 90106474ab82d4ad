"""Contract: streaming (frame by frame, any chunking, with the state saved and restored) gives the batch
result to 1e-12, for every registered capture method that applies to the model."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import accmocap as am
from accmocap.capture import METHODS, STATUS_FLAGGED, STATUS_MISSING, CapturePipeline
from accmocap.simulate.gyro import GyroErrorModel
from accmocap.stream import StateError, load_state, save_state

TOL = 1e-12


def _methods_for(model):
    return [name for name, (_, _, applies, _) in METHODS.items() if applies(model)]


@pytest.fixture(scope="module")
def recordings():
    """Simulated recordings with sensor errors, a unit that stops sending for a while and flagged samples."""
    out = {}
    for name, motion, seconds in (("arm", "arm-swing", 3.0), ("fullbody", "swing", 1.5)):
        m = am.load_model(name)
        # with gyroscopes: a method that takes them (imu) gets them, the others ignore them
        sim = am.simulate(m, am.make_motion(motion, m), duration_s=seconds, rate_hz=100.0, errors=am.REALISTIC, seed=4,
                          gyro=GyroErrorModel())
        rec = sim.recording
        f = rec.f_g.copy()
        f[40:55, 1] = np.nan                      # a unit stops sending for 15 frames
        bad = np.zeros(f.shape[:2], bool)
        bad[70:75, 0] = True                      # the sender flags a unit bad
        out[name] = (m, am.Recording(rec.time_s, f, rec.unit_names, rec.omega_radps), bad)
    return out


def _pipeline(model, method):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CapturePipeline(model, method=method)


def _run_split(pipe, rec, bad, cuts, state_io=None):
    """Run ``rec`` in the chunks given by ``cuts`` (sorted indices); optionally pass the state through a file."""
    state = pipe.init_state()
    tables = []
    edges = [0, *cuts, len(rec)]
    for a, b in zip(edges[:-1], edges[1:]):
        if a == b:
            continue
        tab, state = pipe.step(state, rec.slice(a, b), bad[a:b])
        tables.append(tab)
        if state_io is not None:
            state = state_io(state)
    return tables


def _assert_same(tables, ref):
    q = np.concatenate([t.q_rad for t in tables])
    assert q.shape == ref.q_rad.shape
    assert np.array_equal(np.isnan(q), np.isnan(ref.q_rad))
    assert np.nanmax(np.abs(q - ref.q_rad)) <= TOL
    if ref.sd_rad is None:
        assert all(t.sd_rad is None for t in tables)
    else:
        sd = np.concatenate([t.sd_rad for t in tables])
        assert np.array_equal(np.isnan(sd), np.isnan(ref.sd_rad))
        assert np.nanmax(np.abs(sd - ref.sd_rad)) <= TOL
    assert np.array_equal(np.concatenate([t.time_s for t in tables]), ref.time_s)
    for k, v in ref.extra.items():
        assert np.array_equal(np.concatenate([t.extra[k] for t in tables]), v), k


def _cases():
    for name in ("arm", "fullbody"):
        for method in _methods_for(am.load_model(name)):
            yield pytest.param(name, method, id=f"{name}-{method}")


@pytest.mark.parametrize("name,method", list(_cases()))
def test_frame_by_frame_equals_batch(recordings, name, method):
    m, rec, bad = recordings[name]
    pipe = _pipeline(m, method)
    ref, _ = pipe.step(pipe.init_state(), rec, bad)
    assert ref.extra[f"{m.unit_names[1]}_status"][40:55].tolist() == [STATUS_MISSING] * 15
    assert (ref.extra[f"{m.unit_names[0]}_status"][70:75] & STATUS_FLAGGED).all()
    _assert_same(_run_split(pipe, rec, bad, list(range(1, len(rec)))), ref)


@pytest.mark.parametrize("name,method", list(_cases()))
def test_uneven_chunks_with_saved_state_equal_batch(recordings, name, method, tmp_path):
    m, rec, bad = recordings[name]
    pipe = _pipeline(m, method)
    ref, _ = pipe.step(pipe.init_state(), rec, bad)
    calls = {"n": 0}

    def through_file(state):
        calls["n"] += 1
        path = tmp_path / f"state{calls['n']}.npz"
        save_state(pipe, state, path)
        back = load_state(pipe, path)
        # a fresh pipeline object (a restarted program) must accept the saved state too
        return load_state(_pipeline(m, method), path) if calls["n"] % 2 else back

    cuts = [1, 2, 7, 30, 41, 48, 60, 61, 99, 120]
    _assert_same(_run_split(pipe, rec, bad, cuts, state_io=through_file), ref)
    assert calls["n"] == len(cuts) + 1


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=299), max_size=12).map(sorted))
def test_any_split_of_the_arm_equals_batch(recordings, cuts):
    m, rec, bad = recordings["arm"]
    for method in _methods_for(m):
        pipe = _pipeline(m, method)
        ref, _ = pipe.step(pipe.init_state(), rec, bad)
        _assert_same(_run_split(pipe, rec, bad, cuts), ref)


def test_state_round_trip_keeps_every_value(tmp_path):
    m = am.load_model("arm")
    pipe = _pipeline(m, "gravity")
    nested = {"a": None, "b": [1, 2.5, "x"], "c": True, 3: (0.5, np.nan), "d": {"e": np.float64(1e-300)}}
    state = {"method": {"prev_q": np.array([0.1, -0.2, 1.5]), "P": np.eye(2, dtype=np.float32),
                        "mask": np.array([[True, False]]), "nested": nested},
             "frames": 12, "last_time": -np.inf}
    save_state(pipe, state, tmp_path / "s.npz")
    back = load_state(pipe, tmp_path / "s.npz")
    assert np.array_equal(back["method"]["prev_q"], state["method"]["prev_q"])
    assert back["method"]["P"].dtype == np.float32 and np.array_equal(back["method"]["P"], np.eye(2))
    assert back["method"]["mask"].dtype == bool and back["method"]["mask"].shape == (1, 2)
    bn = back["method"]["nested"]
    assert bn["a"] is None and bn["b"] == [1, 2.5, "x"] and bn["c"] is True and bn["d"] == {"e": 1e-300}
    assert isinstance(bn[3], tuple) and bn[3][0] == 0.5 and np.isnan(bn[3][1])
    assert back["frames"] == 12 and back["last_time"] == -np.inf
    with pytest.raises(StateError, match="state entry state.method.bad has type object"):
        save_state(pipe, {"method": {"bad": object()}}, tmp_path / "x.npz")


def test_state_of_another_model_is_refused(tmp_path):
    arm = _pipeline(am.load_model("arm"), "gravity")
    full = _pipeline(am.load_model("fullbody"), "gravity")
    save_state(arm, arm.init_state(), tmp_path / "arm.npz")
    with pytest.raises(StateError, match="saved for model 'arm'.*this pipeline has model 'fullbody'"):
        load_state(full, tmp_path / "arm.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a state")
    with pytest.raises(StateError, match="is not an accmocap state"):
        load_state(arm, tmp_path / "junk.npz")
    with pytest.raises(am.InputFileError, match="does not exist"):
        load_state(arm, tmp_path / "missing.npz")


def test_pipeline_save_and_load_methods(tmp_path):
    m = am.load_model("arm")
    pipe = _pipeline(m, "gravity")
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=0.5, errors=am.IDEAL)
    _, state = pipe.step(pipe.init_state(), sim.recording)
    pipe.save_state(state, tmp_path / "s.npz")
    back = pipe.load_state(tmp_path / "s.npz")
    assert np.array_equal(back["method"]["prev_q"], state["method"]["prev_q"])
    assert back["last_time"] == state["last_time"] == sim.recording.time_s[-1]


def test_fullbody_preset_is_a_15_segment_two_unit_model():
    m = am.load_model("fullbody")
    assert len(m.segments) == 15
    for seg in m.segments:
        units = m.units_on(seg)
        assert len(units) == 2
        # both units on one line through the segment's joint centre (the segment frame's origin)
        a, b = units[0].position_m, units[1].position_m
        assert np.linalg.norm(np.cross(a, b)) < 1e-12 * max(np.linalg.norm(a) * np.linalg.norm(b), 1)
        assert a @ b > 0 and np.linalg.norm(b) > np.linalg.norm(a)
    # a standing adult: head above 1.5 m, feet near the floor at zero angles
    segs = am.forward_kinematics(m, np.zeros(m.ndof))
    assert 1.4 < segs["head"].p_world_m[0, 1] < 1.7
    assert -0.05 < segs["foot_l"].p_world_m[0, 1] < 0.15


def test_step_leaves_the_given_state_unchanged():
    """``CapturePipeline.step`` must not change the state it is given (a caller may step twice from one
    state, e.g. to retry a chunk); the pipeline copies it unless the method says it only reads it."""
    import copy as _copy
    import pickle

    arm = am.load_model("arm")
    sim = am.simulate(arm, am.make_motion("arm-swing", arm), duration_s=1.0, rate_hz=100.0, seed=0,
                      gyro=GyroErrorModel())      # a method that takes gyroscopes (imu) gets them
    for name, (_f, _d, applies, _r) in METHODS.items():
        if not applies(arm):
            continue
        pipe = CapturePipeline(arm, method=name)
        _, state = pipe.step(pipe.init_state(), sim.recording.slice(0, 40))
        before = pickle.dumps(_copy.deepcopy(state))
        first, s1 = pipe.step(state, sim.recording.slice(40, 60))
        assert pickle.dumps(state) == before, name
        again, _ = pipe.step(state, sim.recording.slice(40, 60))       # the same state twice: the same output
        np.testing.assert_array_equal(again.q_rad, first.q_rad, err_msg=name)
