"""Device files: the shipped default, its Table 3 sensitivities, and one-line errors."""

import statistics

import numpy as np
import pytest

from devices.errors import FileFormatError
from devices.types import DeviceInfo
from feedback.device_config import DEFAULT_DEVICE, load_device_config

# Paper, Table 3: circular-film mV, rectangular-film mV, rigid force N, total force N.
TABLE3 = [
    (5.87, 213, 0.964, 3.074),
    (2.484, 206, 0.432, 3.121),
    (3.290, 212, 0.573, 3.212),
    (4.304, 218, 0.742, 3.334),
    (2.983, 200, 0.514, 3.059),
    (5.018, 214, 0.873, 3.088),
]


def test_default_device_is_the_documented_array():
    dev = load_device_config()
    assert isinstance(dev.info, DeviceInfo)
    assert (dev.rows, dev.cols, dev.sample_rate_hz) == (16, 8, 1000.0)
    assert dev.info.pitch_mm == 1.0
    assert dev.tau_s == 2.0 and dev.area_ratio == 11.6
    assert dev.rigid_mv_per_n.shape == (16, 8) and not dev.rigid_mv_per_n.flags.writeable


def test_default_sensitivities_are_table3_medians():
    rigid = statistics.median(mv / f for mv, _, f, _ in TABLE3)
    total = statistics.median(mv / f for _, mv, _, f in TABLE3)
    dev = load_device_config()
    assert dev.rigid_mv_per_n[0, 0] == pytest.approx(rigid, abs=0.001)
    assert dev.total_mv_per_n[0, 0] == pytest.approx(total, abs=0.01)
    # the rigid film is about ten times less sensitive, as the paper's numbers say
    assert 10 < total / rigid < 13


def test_full_scale_is_a_few_newtons_per_taxel():
    fs = load_device_config().full_scale_n
    assert 4.0 < fs[0, 0, 0] < 7.0  # rigid film
    assert 4.0 < fs[0, 0, 1] < 7.0  # total film


def _write(tmp_path, text):
    p = tmp_path / "dev.toml"
    p.write_text(text)
    return p


def _default_text(**replace):
    text = DEFAULT_DEVICE.read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_per_taxel_sensitivity_array(tmp_path):
    rows = ", ".join("[" + ", ".join(str(5.0 + c) for c in range(8)) + "]" for _ in range(16))
    p = _write(tmp_path, _default_text(**{"rigid_mv_per_n = 5.776": f"rigid_mv_per_n = [{rows}]"}))
    dev = load_device_config(p)
    assert np.array_equal(dev.rigid_mv_per_n[3], 5.0 + np.arange(8))


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("rigid_mv_per_n = 5.776", "rigid_mv_per_n = 0", "'films.rigid_mv_per_n'"),
        ("total_mv_per_n = 66.0", "total_mv_per_n = -1.0", "'films.total_mv_per_n'"),
        ("total_mv_per_n = 66.0", "total_mv_per_n = [[1.0, 2.0]]", "shape 1x2"),
        ("total_mv_per_n = 66.0", "", "'films.total_mv_per_n' is missing"),
        ("tau_s = 2.0", "tau_s = 0.001", "'amplifier.tau_s'"),
        ("rows = 16", "rows = 0", "'device.rows'"),
        ("pitch_mm = 1.0", 'pitch_mm = "one"', "'device.pitch_mm'"),
        ("volts_per_count = [1.0e-6, 1.0e-5]", "volts_per_count = [0.0, 1.0e-5]", "volts_per_count"),
        ("[sensor]", "[sensorx]", "'sensor' is missing"),
        ('schema = "palpate-device-1"', 'schema = "other"', "schema"),
        # absurd magnitudes: counts -> newtons would overflow to inf or divide by ~0
        ("rigid_mv_per_n = 5.776", "rigid_mv_per_n = 1e-320", "'films.rigid_mv_per_n'"),
        ("volts_per_count = [1.0e-6, 1.0e-5]", "volts_per_count = [1e308, 1e308]", "volts_per_count"),
        ("tau_s = 2.0", "tau_s = 1e308", "'amplifier.tau_s'"),
        ("area_ratio = 11.6", "area_ratio = 1e300", "'sensor.area_ratio'"),
    ],
)
def test_bad_device_file_names_the_key(tmp_path, old, new, words):
    p = _write(tmp_path, _default_text(**{old: new}))
    with pytest.raises(FileFormatError) as e:
        load_device_config(p)
    msg = str(e.value)
    assert words in msg and str(p) in msg and "\n" not in msg


def test_unreadable_files(tmp_path):
    with pytest.raises(FileFormatError, match="does not exist"):
        load_device_config(tmp_path / "none.toml")
    p = _write(tmp_path, "[device\nrows = 3")
    with pytest.raises(FileFormatError, match="not valid TOML"):
        load_device_config(p)
