"""Whether a calibration fits its sensor (feedback/calibration_check.py): device, age, gains that moved."""

import datetime as dt
import math

import numpy as np

from feedback.calibration_check import CalibrationFacts, opening_warnings, recalibration_requests
from feedback.health import TaxelFault
from resources import resource_path

SHIPPED = resource_path("calibration", "default.toml").read_bytes()
NOW = dt.datetime(2027, 6, 1, tzinfo=dt.UTC)


def test_the_shipped_calibration_says_what_it_was_made_for_and_how_well_it_fits():
    import tomllib

    doc = tomllib.loads(SHIPPED.decode())
    f = CalibrationFacts.of(SHIPPED)
    assert f.device_id == "palpate-16x8-default-sn13" == doc["equilibration"]["device_id"]
    assert f.rms_ratio_error == doc["fit"]["rms_ratio_error"] and f.gain_sd == doc["equilibration"]["gain_sd"]
    assert f.created == dt.datetime.fromisoformat(doc["created"]) and f.created.date() == dt.date(2026, 12, 25)
    assert opening_warnings(f, "default.toml", "palpate-16x8-default-sn13", 365, NOW) == []


def test_another_device_an_old_file_and_a_file_without_a_device_each_warn_in_one_line():
    other = CalibrationFacts.of(SHIPPED)
    (line,) = opening_warnings(other, "cal.toml", "palpate-16x8-default-sn7", None, NOW)
    assert "made for device palpate-16x8-default-sn13, not for this sensor, palpate-16x8-default-sn7" in line
    assert "\n" not in line
    age_days = (NOW - other.created).days  # 157 for the file made at 14:20 on 2026-12-25
    (line,) = opening_warnings(other, "cal.toml", "palpate-16x8-default-sn13", 100, NOW)
    assert f"{age_days} days old (made 2026-12-25)" in line and "max_age_days = 100" in line
    assert opening_warnings(other, "cal.toml", "palpate-16x8-default-sn13", age_days, NOW)  # a day over: warns
    assert opening_warnings(other, "cal.toml", "palpate-16x8-default-sn13", age_days + 1, NOW) == []
    anonymous = CalibrationFacts.of(SHIPPED.replace(b'device_id = "palpate-16x8-default-sn13"\ndata_source', b"data_source"))
    (line,) = opening_warnings(anonymous, "old.toml", "palpate-16x8-default-sn13", None, NOW)
    assert "names no device" in line and "cannot check" in line
    broken = CalibrationFacts.of(b"\xff not toml")
    assert broken.created is None and broken.device_id == ""  # warns that it cannot be checked, never raises


def test_a_moved_gain_asks_for_recalibration_only_beyond_the_calibrations_uncertainty():
    fault = np.zeros((4, 3), np.int8)
    films = np.zeros((4, 3), np.int8)
    fault[1, 2], films[1, 2] = TaxelFault.GAIN, 0b01  # the rigid film
    fault[3, 0], films[3, 0] = TaxelFault.GAIN, 0b10  # the total film
    fault[0, 0] = TaxelFault.DEAD  # not a gain: never asks
    departure = np.zeros((4, 3))
    departure[1, 2], departure[3, 0] = math.log(1.3), math.log(1 / 0.8)
    asked = recalibration_requests(fault, films, departure, 0.0005)
    assert [(q["taxel"], q["film"], q["gain"]) for q in asked] == [("r1c2", "rigid", 1.3), ("r3c0", "total", 0.8)]
    # a calibration whose gains are uncertain by 10 %: a 30 % rise and a 20 % drop are both within 3 sd of it
    assert [q["taxel"] for q in recalibration_requests(fault, films, departure, 0.1)] == []
    assert len(recalibration_requests(fault, films, departure, None)) == 2  # no gain calibrated: any move asks
