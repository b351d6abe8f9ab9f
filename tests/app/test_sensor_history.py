"""Each sensor's history and the warnings about its calibration, as a user meets them: real commands, real files.

Calibration files made for another device, made long ago, or written before calibration files named
their device, are written to disk here; the sessions are simulated (the simulated device names itself
``palpate-16x8-default-sn13`` in its frames, as the shipped calibration says it was made for).
"""

import json
import tomllib

from devices.log import open_recording
from resources import resource_path
from tests.app.test_cli_devices import palpate

SHIPPED = resource_path("calibration", "default.toml").read_text()
SIM_DEVICE = "palpate-16x8-default-sn13"


def _sim(tmp_path, name, *args, seconds=8, seed=0):
    log = tmp_path / f"{name}.mcap"
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "45", "15", "--duration",
                   str(seconds), "--seed", str(seed), "--out", str(log), *args, timeout=240)
    assert proc.returncode == 0, proc.stderr
    return log, proc


def _events(log, kind):
    with open_recording(log) as rec:
        return [e for e in rec.events if e.kind == kind]


def test_a_calibration_for_another_device_an_old_one_and_one_naming_none_warn_in_one_line(tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(SHIPPED.replace(f'device_id = "{SIM_DEVICE}"\ndata', 'device_id = "palpate-16x8-default-sn7"\ndata'))
    old = tmp_path / "old.toml"
    created = next(line for line in SHIPPED.splitlines() if line.startswith("created = "))
    old.write_text(SHIPPED.replace(created, 'created = "2024-03-01T09:00:00+00:00"'))
    unnamed = tmp_path / "unnamed.toml"
    unnamed.write_text(SHIPPED.replace(f'device_id = "{SIM_DEVICE}"\n', "", 1))
    device = tmp_path / "device.toml"
    device.write_text(resource_path("devices", "default.toml").read_text() + "\n[calibration]\nmax_age_days = 365\n")
    expect = {other: "was made for device palpate-16x8-default-sn7, not for this sensor, " + SIM_DEVICE,
              old: "days old (made 2024-03-01), older than the device file's [calibration] max_age_days = 365",
              unnamed: "names no device (written before calibration files did): cannot check"}
    for cal, words in expect.items():
        log, proc = _sim(tmp_path, cal.stem, "--calibration", str(cal), "--device-file", str(device), seconds=3)
        warnings = [line for line in proc.stderr.splitlines() if "warning: calibration" in line]
        assert len(warnings) == 1 and words in warnings[0], proc.stderr
        text = warnings[0].split("warning: ", 1)[1]
        assert [e.text for e in _events(log, "calibration")] == [text]
        # analysing the log later says it too, of the calibration embedded in it: one line, and in --json
        said = text.replace(f"calibration {cal.name} ", f"calibration {cal.name} (embedded in the log) ", 1)
        proc = palpate("analyze", "--json", str(log), timeout=120)
        assert proc.returncode == 0 and proc.stderr.count(f"palpate analyze: warning: {said}") == 1, proc.stderr
        assert json.loads(proc.stdout)["calibration_warnings"] == [said]
    # the shipped calibration with the shipped device: nothing to say, now or in analysis
    log, proc = _sim(tmp_path, "fine", seconds=2)
    assert "warning" not in proc.stderr
    proc = palpate("analyze", "--json", str(log), timeout=120)
    assert json.loads(proc.stdout)["calibration_warnings"] == [] and "warning" not in proc.stderr
    # the one Session loop (record, the window) says the same, on the command line and in its log
    out = tmp_path / "rec.mcap"
    proc = palpate("record", "--source", "sim:liver-with-tumour", "--calibration", str(other), "--duration", "1.5",
                   "--out", str(out), timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("palpate record: warning: calibration other.toml was made for device "
                             "palpate-16x8-default-sn7") == 1, proc.stderr
    assert len(_events(out, "calibration")) == 1 and len(_events(out, "health")) == 1


def test_a_gain_that_moved_asks_for_recalibration_on_the_command_line_and_in_the_log(tmp_path):
    log, proc = _sim(tmp_path, "gain", "--fault", "gain=1.3:10,3,rigid", seconds=10)
    asked = [line for line in proc.stderr.splitlines() if "recalibrate the sensor" in line]
    assert len(asked) == 1 and "r10c3 rigid film x1." in asked[0], proc.stderr
    factor = float(asked[0].split("r10c3 rigid film x", 1)[1].split()[0])
    assert 1.15 <= factor <= 1.45  # as injected, 1.3, measured against its neighbours
    (event,) = _events(log, "recalibrate")
    assert event.data["taxels"][0]["taxel"] == "r10c3" and event.data["taxels"][0]["film"] == "rigid"
    _clean, proc = _sim(tmp_path, "clean", seconds=10)
    assert "recalibrate" not in proc.stderr


def test_each_sensors_history_holds_its_calibrations_equilibrations_tares_and_drift(tmp_path):
    runs = (("clean", (), 45), ("drifting", ("--fault", "drift=40:5,3,total"), 45),
            ("gain", ("--fault", "gain=1.3:10,3,rigid"), 12))
    for seed, (name, args, seconds) in enumerate(runs):
        _sim(tmp_path, name, *args, seconds=seconds, seed=seed)
    out = palpate("library", "devices", "--json")
    assert out.returncode == 0, out.stderr
    (dev,) = json.loads(out.stdout)["devices"]
    assert dev["device_id"] == SIM_DEVICE and dev["sessions"] == 3
    (cal,) = dev["calibrations"]
    shipped = tomllib.loads(SHIPPED)
    assert cal["file"].endswith("resources/calibration/default.toml") and cal["created"] == shipped["created"]
    assert cal["fit_error"] == shipped["fit"]["rms_ratio_error"] and cal["fit_error_is"] == "[fit] rms_ratio_error"
    assert cal["made_for"] == SIM_DEVICE and cal["for_this_device"] is True and cal["sessions"] == 3
    (eq,) = dev["equilibrations"]
    assert eq["measured_on"] == SIM_DEVICE and eq["gain_sd"] == shipped["equilibration"]["gain_sd"]
    assert eq["sessions_applied"] == 3  # the simulated device is the one it was measured on
    history = {s["log"].rsplit("/", 1)[1]: s for s in dev["history"]}
    # grasping every 2.8 s never leaves the jaw open and still for the 2 s an automatic tare needs
    assert [s["tares"] for s in history.values()] == [0, 0, 0] and dev["tares"] == 0
    drifting = history["drifting.mcap"]["drift_counts_per_min"]["total"]
    assert drifting["taxel"] == "r5c3" and 0.6 * 2400 <= drifting["max_counts_per_min"] <= 1.2 * 2400, drifting
    clean = history["clean.mcap"]["drift_counts_per_min"]
    assert max(abs(clean[f]["max_counts_per_min"]) for f in ("rigid", "total")) < 0.1 * 2400, clean
    assert history["gain.mcap"]["drift_counts_per_min"] == {"rigid": None, "total": None}  # 12 s: too short
    assert dev["max_drift_counts_per_min"]["total"]["taxel"] == "r5c3"
    assert [r["text"].split(":")[0] for r in dev["recalibrations"]] == ["recalibrate the sensor"]
    assert history["gain.mcap"]["masked"] == {"r10c3": "gain moved"}
    text = palpate("library", "devices").stdout
    assert "made for this device), fit error 0.0009 (RMS ratio): 3 session(s)" in text
    assert "fastest total film drift" in text and "at r5c3" in text and "recalibration asked" in text


def _banner_pixels(png) -> int:
    """Pixels of the sensor banner's amber (#f5b041) in a window screenshot."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(str(png))[..., :3] * 255).astype(int)
    return int(((abs(img[..., 0] - 245) < 6) & (abs(img[..., 1] - 176) < 6) & (abs(img[..., 2] - 65) < 6)).sum())


def test_the_window_shows_the_calibration_warning_over_the_jaw_in_a_real_screenshot(tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(SHIPPED.replace(f'device_id = "{SIM_DEVICE}"\ndata', 'device_id = "palpate-16x8-default-sn7"\ndata'))
    shots = {}
    for name, args in (("warned", ("--calibration", str(other))), ("clean", ())):
        shots[name] = tmp_path / f"{name}.png"
        proc = palpate("screenshot", "--source", "sim:liver-with-tumour", *args, "--after", "1.5",
                       "--out", str(shots[name]), timeout=180)
        assert proc.returncode == 0, proc.stderr[-2000:]
    assert _banner_pixels(shots["warned"]) > 5000  # a band across the view, 640 px wide
    assert _banner_pixels(shots["clean"]) == 0


def test_a_replayed_gain_fault_asks_for_recalibration_over_the_jaw(tmp_path):
    log, _proc = _sim(tmp_path, "gain", "--fault", "gain=1.3:10,3,rigid", seconds=8)
    shot = tmp_path / "gain.png"
    proc = palpate("screenshot", "--source", f"log:{log}", "--after", "6", "--out", str(shot), timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _banner_pixels(shot) > 5000  # the log's calibration is its device's: the banner is the request


def test_the_selected_taxel_shows_its_drift_offset_in_the_window_and_the_log_tells_it(tmp_path):
    import re

    log, _proc = _sim(tmp_path, "drift", "--fault", "drift=10:5,3,total", seconds=14)
    drift = _events(log, "drift_offset")
    assert [t["taxel"] for e in drift for t in e.data["taxels"]] == ["r5c3"]  # once, and only the drifting film
    assert drift[0].data["taxels"][0]["film"] == "total" and drift[0].data["taxels"][0]["offset_counts"] >= 100
    health = _events(log, "health")[-1].data
    assert "drift_offset" not in health.get("masked", {})
    panels = {}
    for taxel in ("5,3", "5,4"):
        shot = tmp_path / f"drift-{taxel}.png"
        proc = palpate("screenshot", "--source", f"log:{log}", "--after", "13", "--select", taxel, "--json",
                       "--out", str(shot), timeout=240)
        assert proc.returncode == 0, proc.stderr[-2000:]
        panels[taxel] = json.loads(proc.stdout)["selected_taxel"]
        assert shot.stat().st_size > 10000
    assert re.fullmatch(r"total \+\d+ counts \(compensated\)", panels["5,3"]["drift offset"]), panels["5,3"]
    assert panels["5,4"]["drift offset"] == "none"
    assert panels["5,3"]["contact"] == panels["5,4"]["contact"]  # not held in a contact of its own
    proc = palpate("analyze", "--json", str(log), timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    taxel = {(t["row"], t["col"]): t["health"]["drift_offset_counts"] for t in result["taxels"]}
    assert taxel[(5, 3)]["total"]["largest_counts"] >= 100 and taxel[(5, 3)]["rigid"]["first_s"] is None
    assert all(f["largest_counts"] == 0 for k, v in taxel.items() if k != (5, 3) for f in v.values())
    assert [t["name"] for t in result["health"]["drift_compensated"]] == ["r5c3"]
