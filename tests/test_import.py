"""``accmocap import`` on small files made here: every reading rule of docs/import.md against the values
the file was written from (the independent side), and every bad input named."""

import json

import numpy as np
import pytest

from accmocap import G0_MPS2
from accmocap.cli import main
from accmocap.errors import InputFileError, RecordingFormatError
from accmocap.io.importer import import_recording, load_import_spec, parse_import_spec, shipped_specs
from accmocap.io.tables import read_recording_csv
from accmocap.model import load_model


def truth(n=50, k=2, seed=0):
    rng = np.random.default_rng(seed)
    f = rng.normal(size=(n, k, 3))
    f /= np.linalg.norm(f, axis=2, keepdims=True)             # 1 g each
    return f, rng.normal(size=(n, k, 3))                     # specific force (g), rates (rad/s)


SPEC = '''
name = "t"
[read]
delimiter = "{delim}"
comment = ["#", "//"]
skip_rows = 1
header_rows = 2
[time]
column = "Time/ms"
unit = "ms"
[acc]
unit = "m/s^2"
[gyro]
unit = "deg/s"
[[units]]
name = "a"
x = "-Acc A/Y"
y = "Acc A/Z"
z = "Acc A/X"
gx = "Gyr A/X"
gy = "Gyr A/Y"
gz = "Gyr A/Z"
[[units]]
name = "b"
x = "#7"
y = "#8"
z = "-#9"
gx = "#10"
gy = "#11"
gz = "#12"
'''


def write_two_unit_file(path, f, w, delim=";", t_ms=None):
    """A device-like file: a metadata line, comment lines, a two-line header with merged group cells;
    unit a's axes stored permuted and negated, unit b's z negated; m/s^2, deg/s, ms."""
    n = len(f)
    t_ms = np.arange(n) * 10.0 if t_ms is None else t_ms
    lines = ["Device: test logger", "# a comment", "// another",
             delim.join(["Time", "Acc A", "", "", "Gyr A", "", "", "Acc B", "", "", "Gyr B", "", ""]),
             delim.join(["ms"] + ["X", "Y", "Z"] * 4)]
    for i in range(n):
        a = f[i, 0] * G0_MPS2
        b = f[i, 1] * G0_MPS2
        ga, gb = np.degrees(w[i, 0]), np.degrees(w[i, 1])
        # file columns: A X, Y, Z hold unit a's (z, -x, y); B holds (x, y, -z)
        row = [t_ms[i], a[2], -a[0], a[1], *ga, b[0], b[1], -b[2], *gb]
        lines.append(delim.join(repr(float(v)) for v in row))
        if i == n // 2:
            lines.append("# a comment inside the data")
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("delim, given", [(";", True), (",", False), ("\t", False)])
def test_reading_rules_recover_the_values_written(tmp_path, delim, given):
    f, w = truth()
    write_two_unit_file(tmp_path / "log.txt", f, w, delim)
    sp = parse_import_spec(SPEC.replace('delimiter = "{delim}"', 'delimiter = ";"' if given else 'delimiter = "auto"'))
    res = import_recording(sp, [tmp_path / "log.txt"])
    # the written values, through the spec's signs and permutation, m/s^2 -> g, deg/s -> rad/s, ms -> s
    np.testing.assert_allclose(res.recording.f_g, f, atol=1e-12)
    np.testing.assert_allclose(res.gyro_radps, w, atol=1e-12)
    np.testing.assert_allclose(res.recording.time_s, np.arange(len(f)) * 0.01, atol=1e-15)
    assert res.recording.unit_names == ["a", "b"]
    assert res.report.samples_out == len(f) and res.report.acc_unit_in == "m/s^2"


def test_cli_writes_a_recording_the_pipeline_reads_with_and_without_gyro(tmp_path):
    f, w = truth()
    write_two_unit_file(tmp_path / "log.txt", f, w)
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.replace("{delim}", ";"))
    assert main(["import", str(spec), str(tmp_path / "log.txt"), "--out", str(tmp_path / "rec.csv"),
                 "--report", str(tmp_path / "rep.json")]) == 0
    model = load_model("link2dof").replace_units([{"name": "a", "segment": "link", "position": [0, -0.1, 0]},
                                                   {"name": "b", "segment": "link", "position": [0, -0.2, 0]}])
    rec = read_recording_csv(tmp_path / "rec.csv", model)
    np.testing.assert_allclose(rec.f_g, f, atol=5e-9)            # 9 significant digits in the file
    np.testing.assert_allclose(rec.omega_radps, w, atol=5e-8)     # gyroscope columns by default, rad/s
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert rep["format"] == "accmocap-import-report" and rep["samples_out"] == len(f)
    assert main(["import", str(spec), str(tmp_path / "log.txt"), "--out", str(tmp_path / "acc.csv"), "--no-gyro"]) == 0
    assert (tmp_path / "acc.csv").read_text().splitlines()[0] == "time,a_x,a_y,a_z,b_x,b_y,b_z"
    assert main(["import", str(spec), str(tmp_path / "log.txt"), "--out", str(tmp_path / "recg.csv"), "--gyro"]) == 0
    header = (tmp_path / "recg.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["time", "a_x", "a_y", "a_z", "a_gx", "a_gy", "a_gz"]
    data = np.loadtxt(tmp_path / "recg.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[:, 4:7], w[:, 0], atol=5e-8)


def one_file_per_unit_spec(time_part):
    return f'''
name = "per-unit"
[read]
delimiter = ","
{time_part}
[acc]
unit = "g"
[[units]]
name = "a"
file = "unit_a.csv"
x = "ax"
y = "ay"
z = "az"
[[units]]
name = "b"
file = "unit_b*.csv"
x = "ax"
y = "ay"
z = "az"
'''


def test_one_file_per_unit_matched_by_counter_unwrapped(tmp_path):
    """Two loggers with a wrapping packet counter, starting and stopping at different packets: the
    common packets are kept (rows without a match dropped and counted), time = counter / rate."""
    f, _ = truth(n=40)
    counter = (65530 + np.arange(40)) % 65536                    # wraps after 6 rows
    for name, k, rows in (("unit_a.csv", 0, slice(0, 35)), ("unit_b_1.csv", 1, slice(3, 40))):
        lines = ["PacketCounter,ax,ay,az"] + [f"{counter[i]}," + ",".join(repr(float(v)) for v in f[i, k])
                                              for i in range(40)[rows]]
        (tmp_path / name).write_text("\n".join(lines) + "\n")
    (tmp_path / "notes.md").write_text("not a data file\n")
    sp = parse_import_spec(one_file_per_unit_spec('[time]\ncolumn = "PacketCounter"\nunit = "counter"\n'
                                                  'rate_hz = 100.0\ncounter_wrap = 65536'))
    res = import_recording(sp, [tmp_path])
    np.testing.assert_allclose(res.recording.f_g, f[3:35], atol=1e-15)
    np.testing.assert_allclose(np.diff(res.recording.time_s), 0.01, atol=1e-12)
    assert res.report.rows_unmatched_dropped == 3 + 5


def test_time_from_a_rate_and_in_microseconds(tmp_path):
    f, _ = truth(n=20, k=1)
    (tmp_path / "r.csv").write_text("ax,ay,az\n" + "\n".join(",".join(repr(float(v)) for v in f[i, 0]) for i in range(20)))
    spec = '[time]\nrate_hz = 40.0\n[[units]]\nname = "a"\nx = "ax"\ny = "ay"\nz = "az"\n'
    res = import_recording(parse_import_spec(spec), [tmp_path / "r.csv"])
    np.testing.assert_allclose(res.recording.time_s, np.arange(20) / 40.0, atol=1e-15)
    (tmp_path / "u.csv").write_text("t,ax,ay,az\n" + "\n".join(
        f"{1_000_000 + 8000 * i}," + ",".join(repr(float(v)) for v in f[i, 0]) for i in range(20)))
    res = import_recording(parse_import_spec(spec.replace("rate_hz = 40.0", 'column = "t"\nunit = "us"')),
                           [tmp_path / "u.csv"])
    np.testing.assert_allclose(res.recording.time_s, 1.0 + 0.008 * np.arange(20), atol=1e-12)


def held_file(tmp_path):
    """A 100 Hz row clock whose accelerometer updates every 4th row (sample-and-hold), with two rows
    that repeat the previous time: the kept samples are the updates, at 25 Hz."""
    t_upd = np.arange(30) * 0.04
    rng = np.random.default_rng(1)
    vals = rng.normal(size=(30, 3))
    rows = []
    for i in range(120):
        rows.append((i * 0.01, vals[i // 4]))
        if i in (41, 77):
            rows.append((i * 0.01, vals[i // 4]))              # a repeated time
    (tmp_path / "h.csv").write_text("time;ax;ay;az\n" + "\n".join(
        f"{t:.2f};" + ";".join(repr(float(v)) for v in x) for t, x in rows))
    return t_upd, vals


def test_repeated_and_held_rows_are_counted_dropped_or_merged(tmp_path):
    t_upd, vals = held_file(tmp_path)
    base = '[read]\ndelimiter = ";"\n[time]\ncolumn = "time"\n[[units]]\nname = "a"\nx = "ax"\ny = "ay"\nz = "az"\n'
    with pytest.raises(RecordingFormatError, match=r"h.csv, row 44: time 0.41 s repeats the previous row's \(2 such rows\)"):
        import_recording(parse_import_spec(base), [tmp_path / "h.csv"])
    res = import_recording(parse_import_spec(base + '[rows]\nrepeated = "drop"\nheld = "drop"\n'), [tmp_path / "h.csv"])
    np.testing.assert_allclose(res.recording.time_s, t_upd, atol=1e-12)
    np.testing.assert_allclose(res.recording.f_g[:, 0], vals, atol=1e-15)
    assert res.report.rows_repeated_time == 2 and res.report.rows_held == 90
    assert res.report.held_rows_per_unit == {"a": 90}
    # merge: the mean of rows with one time (here equal rows, so the same values); held rows kept
    res = import_recording(parse_import_spec(base + '[rows]\nrepeated = "merge"\n'), [tmp_path / "h.csv"])
    assert len(res.recording) == 120 and res.report.rows_held == 90 and res.report.held_action == "keep"


def test_merge_averages_rows_of_one_time(tmp_path):
    (tmp_path / "m.csv").write_text("time,ax,ay,az\n0,1,0,0\n0.01,1,2,0\n0.01,3,0,0\n0.02,0,0,1\n")
    spec = '[time]\ncolumn = "time"\n[rows]\nrepeated = "merge"\n[[units]]\nname = "a"\nx = "ax"\ny = "ay"\nz = "az"\n'
    res = import_recording(parse_import_spec(spec), [tmp_path / "m.csv"])
    np.testing.assert_allclose(res.recording.f_g[:, 0], [[1, 0, 0], [2, 1, 0], [0, 0, 1]])


def test_resampling_is_linear_interpolation_onto_a_uniform_grid(tmp_path):
    """Irregular samples of a straight line (exact for linear interpolation) and of a sine (error
    bounded by h^2 max|f''| / 8 for linear interpolation, h the largest input step)."""
    rng = np.random.default_rng(4)
    t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0, 2, 200)]))
    x = np.column_stack([1 + 0.5 * t, np.sin(3 * t), np.zeros_like(t)])
    (tmp_path / "i.csv").write_text("time,ax,ay,az\n" + "\n".join(",".join(repr(float(v)) for v in [tt, *xx])
                                                                 for tt, xx in zip(t, x)))
    spec = '[time]\ncolumn = "time"\n[rows]\nresample_hz = 50.0\n[[units]]\nname = "a"\nx = "ax"\ny = "ay"\nz = "az"\n'
    res = import_recording(parse_import_spec(spec), [tmp_path / "i.csv"])
    tu = res.recording.time_s
    np.testing.assert_allclose(tu, np.arange(101) / 50.0, atol=1e-12)
    np.testing.assert_allclose(res.recording.f_g[:, 0, 0], 1 + 0.5 * tu, atol=1e-12)
    h = np.diff(t).max()
    assert np.abs(res.recording.f_g[:, 0, 1] - np.sin(3 * tu)).max() <= h ** 2 * 9 / 8 + 1e-12
    assert "linear interpolation onto 50 Hz" in res.report.resampled


def test_counts_with_a_scale_and_npz_arrays(tmp_path):
    f, w = truth(n=30, k=1)
    np.savez(tmp_path / "d.npz", acc=f[:, 0] * 4096.0, gyr=w[:, 0], rate=np.array(200.0))
    spec = ('[read]\nformat = "npz"\n[time]\nrate_hz = "rate"\n[acc]\nunit = "counts"\ncounts_per_g = 4096\n'
            '[[units]]\nname = "a"\nx = "acc:0"\ny = "acc:1"\nz = "-acc:2"\ngx = "gyr:0"\ngy = "gyr:1"\ngz = "gyr:2"\n')
    res = import_recording(parse_import_spec(spec), [tmp_path / "d.npz"])
    np.testing.assert_allclose(res.recording.f_g[:, 0], f[:, 0] * [1, 1, -1], atol=1e-15)
    np.testing.assert_allclose(res.recording.time_s, np.arange(30) / 200.0)
    np.testing.assert_allclose(res.gyro_radps[:, 0], w[:, 0])


BASE = '[time]\ncolumn = "time"\n[[units]]\nname = "a"\nx = "ax"\ny = "ay"\nz = "az"\n'


@pytest.mark.parametrize("spec, match", [
    ("[[units]]\nname = 'a'\nx = 'ax'\ny = 'ay'\nz = 'az'\n", r"\[time\] needs a 'column', a 'rate_hz' .* or a 'rate_pattern'"),
    (BASE.replace('column = "time"', "rate_pattern = 'Rate (x'"), r"time.rate_pattern is not a regular expression"),
    (BASE.replace('column = "time"', "rate_pattern = 'Rate'"), r"rate_pattern needs exactly one group"),
    (BASE.replace('column = "time"', 'column = "time"\nunit = "minutes"'), r"time.unit must be one of 's', 'ms'"),
    (BASE + "[acc]\nunit = 'counts'\n", r"acc.unit = 'counts' needs acc.counts_per_g"),
    (BASE + "[acc]\nunit = 'mg'\n", r"acc.unit must be one of 'g', 'm/s\^2', 'counts'"),
    (BASE + "[rows]\nrepeated = 'average'\n", r"rows.repeated must be one of 'error', 'merge', 'drop'"),
    (BASE + "[rows]\nresample_hz = -5\n", r"rows.resample_hz must be a positive number"),
    (BASE.replace('z = "az"', 'zz = "az"'), r"units\[0\]: unknown field\(s\) 'zz'"),
    (BASE.replace('z = "az"\n', 'z = "az"\ngx = "g"\n'), r"give all of gx, gy, gz or none"),
    (BASE + "[read]\ndelimiter = '::'\n", r"read.delimiter must be 'auto' or one of"),
    ("colour = 1\n" + BASE, r"top level: unknown field\(s\) 'colour'"),
    ('[time]\nrate_hz = 10\n', r"needs at least one \[\[units\]\]"),
])
def test_bad_specs_name_the_field_and_the_fix(spec, match):
    with pytest.raises(RecordingFormatError, match=match):
        parse_import_spec(spec, source="s.toml")


def test_bad_files_name_the_file_row_and_column(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("time,ax,ay,az\n0,1,0,0\n0.1,1,oops,0\n0.2,1,0,0\n")
    with pytest.raises(RecordingFormatError, match=r"x.csv, row 3, column 'ay': 'oops' is not a number"):
        import_recording(parse_import_spec(BASE), [p])
    res = import_recording(parse_import_spec(BASE + "[rows]\nmissing = 'drop'\n"), [p])
    assert len(res.recording) == 2 and res.report.rows_missing_dropped == 1
    p.write_text("time,ax,ay,az\n0,1,0,0\n0.1,1,,0\n")
    with pytest.raises(RecordingFormatError, match=r"row 3, column 'ay': is empty or not a number"):
        import_recording(parse_import_spec(BASE), [p])
    p.write_text("time,ax,ay,az\n0,1,0,0\n0.2,1,0,0\n0.1,1,0,0\n")
    with pytest.raises(RecordingFormatError, match=r"row 4: time 0.1 s goes back"):
        import_recording(parse_import_spec(BASE), [p])
    with pytest.raises(RecordingFormatError, match=r"has no column 'ax2' \(columns: time, ax, ay, az\)"):
        import_recording(parse_import_spec(BASE.replace('"ax"', '"ax2"')), [p])
    with pytest.raises(InputFileError, match=r"does not exist"):
        import_recording(parse_import_spec(BASE), [tmp_path / "missing.csv"])
    with pytest.raises(InputFileError, match=r"unknown import spec 'nope'"):
        load_import_spec("nope")


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    p = tmp_path / "x.csv"
    p.write_text("time,ax,ay,az\n0,1,0,0\n0,1,0,0\n")
    spec = tmp_path / "s.toml"
    spec.write_text(BASE)
    assert main(["import", str(spec), str(p), "--out", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "repeats the previous row" in err[0]


def test_every_shipped_spec_parses_and_its_model_loads_with_matching_units():
    assert len(shipped_specs()) >= 8
    for name in shipped_specs():
        sp = load_import_spec(name)
        mp = sp.model_path()
        assert mp is not None, name
        model = load_model(str(mp))
        assert model.unit_names == [u.name for u in sp.units], name


def test_rate_read_from_a_metadata_line(tmp_path):
    """'// Update Rate: 50.0Hz' (an Xsens-style comment) or a skipped metadata line gives the rate."""
    f, _ = truth(n=10, k=1)
    body = "ax;ay;az\n" + "\n".join(";".join(repr(float(v)) for v in f[i, 0]) for i in range(10))
    (tmp_path / "c.txt").write_text("// Update Rate: 50.0Hz\n// other\n" + body)
    spec = ("[read]\ndelimiter = ';'\ncomment = '//'\n[time]\nrate_pattern = 'Update Rate: ([0-9.]+) ?Hz'\n"
            "[[units]]\nname = 'a'\nx = 'ax'\ny = 'ay'\nz = 'az'\n")
    res = import_recording(parse_import_spec(spec), [tmp_path / "c.txt"])
    np.testing.assert_allclose(res.recording.time_s, np.arange(10) / 50.0)
    (tmp_path / "m.txt").write_text("Sample Rate:;128;Hz\n" + body)
    spec2 = spec.replace("comment = '//'", "skip_rows = 1").replace("'Update Rate: ([0-9.]+) ?Hz'", "'Sample Rate:;([0-9.]+)'")
    res = import_recording(parse_import_spec(spec2), [tmp_path / "m.txt"])
    np.testing.assert_allclose(res.recording.time_s, np.arange(10) / 128.0)
    (tmp_path / "n.txt").write_text(body)
    with pytest.raises(RecordingFormatError, match=r"no metadata line matches time.rate_pattern"):
        import_recording(parse_import_spec(spec), [tmp_path / "n.txt"])
