"""Units and conventions at the door (issue 13, item 2): capture, batch and stream refuse, with one line,
a recording in m/s^2, in counts, or with a unit upside down against the model; a correct one passes."""

import numpy as np
import pytest

from accmocap import G0_MPS2, model_from_toml, simulate
from accmocap.calibrate.door import UnitsAtTheDoorError, check_at_the_door
from accmocap.capture import capture_files
from accmocap.cli import main
from accmocap.io.tables import Recording, write_recording_csv
from accmocap.simulate.motions import PiecewiseStaticMotion

KNEE = '''
name = "knee"
[[joints]]
name = "knee"
parent = "world"
segment = "shank"
origin = [0.0, 0.0, 0.0]
axes = "z"
limits = [[-60, 60]]

[[units]]
name = "a"
segment = "shank"
position = [0.0, -0.1, 0.0]

[[units]]
name = "b"
segment = "shank"
position = [0.0, -0.3, 0.0]
'''


def recording(scale=1.0, flip_b=False):
    """Two static poses within the knee's limits (10 s each), default sensor errors (noise, bias)."""
    m = model_from_toml(KNEE)
    sim = simulate(m, PiecewiseStaticMotion(np.radians([[10.0], [-30.0]]), hold_s=3.0), rate_hz=50.0, seed=2)
    f = sim.recording.f_g * scale
    if flip_b:
        f = f.copy()
        f[:, 1, :2] *= -1            # unit b turned half a turn about its z: reads "up" reversed in x-y
    return m, Recording(sim.recording.time_s, f, sim.recording.unit_names)


def test_a_correct_recording_passes():
    m, rec = recording()
    check_at_the_door(m, rec)        # no exception


@pytest.mark.parametrize("scale, match", [
    (G0_MPS2, r"readings look like m/s\^2, not g \(a \|f\| = 9\.8\d\d, b \|f\| = 9\.8\d\d at rest.*divide by 9\.80665"),
    (2048.0, r"readings look like raw counts, not g \(a \|f\| = 20\d\d.*counts per g"),
])
def test_scale_errors_are_refused_with_what_was_seen_and_the_fix(scale, match):
    m, rec = recording(scale)
    with pytest.raises(UnitsAtTheDoorError, match=match):
        check_at_the_door(m, rec, source="rec.csv")


def test_a_unit_upside_down_against_the_limits_is_refused():
    """The knee allows +-60 deg, so the rest reading is within 60 deg of the unit's +y; unit b reads it
    reversed. On the first (longest-first) pose, 10 deg, the reversed reading is 180 - 10 - 60 = 110 deg
    from the nearest allowed reading (q = -60); the tolerance, 3 deg, covers the simulated bias and
    noise. Unit a is fine and not named."""
    m, rec = recording(flip_b=True)
    with pytest.raises(UnitsAtTheDoorError, match=r"upside down against model 'knee': b \((\d+) deg") as e:
        check_at_the_door(m, rec)
    import re
    assert abs(int(re.search(r"b \((\d+) deg", str(e.value)).group(1)) - 110) <= 3
    assert " a (" not in str(e.value)
    # without limits every direction is a pose: nothing to refuse
    free = model_from_toml(KNEE.replace("limits = [[-60, 60]]\n", ""))
    check_at_the_door(free, rec)


@pytest.mark.parametrize("what", ["capture", "batch", "stream"])
def test_commands_refuse_m_per_s2_with_one_line_and_exit_2(tmp_path, capsys, what):
    m, rec = recording(G0_MPS2)
    (tmp_path / "knee.toml").write_text(KNEE)
    path = tmp_path / "rec.csv"
    write_recording_csv(path, rec)
    if what == "capture":
        argv = ["capture", str(tmp_path / "knee.toml"), str(path), "--out", str(tmp_path / "out")]
    elif what == "stream":
        argv = ["stream", str(tmp_path / "knee.toml"), "--source", str(path), "--out", str(tmp_path / "out")]
    else:
        with pytest.raises(UnitsAtTheDoorError):          # batch runs capture_files per recording
            capture_files(str(tmp_path / "knee.toml"), path, tmp_path / "out")
        return
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "m/s^2" in err[0] and "9.80665" in err[0]
