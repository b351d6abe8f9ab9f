"""Sensor health on the command line: probe names faulty taxels, analyze and info give each taxel's state."""

import json

from devices.log import open_recording
from tests.app.test_cli_devices import palpate


def test_probe_names_dead_stuck_and_noisy_taxels_of_an_emulated_sensor(tmp_path):
    from devices.emulator import Emulator, SyntheticGenerator, default_info
    from devices.sensor_faults import FaultedGenerator, SensorFault

    link = str(tmp_path / "sensor")
    faults = [SensorFault.parse(f) for f in ("dead:3,1,total", "noisy=100:1,2,rigid", "stuck:0,0")]
    generator = FaultedGenerator(SyntheticGenerator(default_info(4, 3, 500.0)), faults)  # 20 counts of noise
    with Emulator(link, generator):
        proc = palpate("probe", "--port", link, "--duration", "5", "--json")
        text = palpate("probe", "--port", link, "--duration", "4")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["taxel_health"]["hops"] >= 100, report["frames"]  # 2.5 s or more of frames
    found = {(t["name"], tuple(t["films"]), t["fault"]) for t in report["taxel_health"]["at_fault"]}
    assert found == {("r3c1", ("total",), "dead"), ("r1c2", ("rigid",), "noisy"),
                     ("r0c0", ("rigid", "total"), "stuck")}
    noisy = next(t for t in report["taxel_health"]["at_fault"] if t["name"] == "r1c2")
    assert noisy["noise_counts"][0] > 80 > 40 > noisy["noise_counts"][1]  # its rigid film, not its total
    assert text.returncode == 0 and "taxel health: 3 taxels at fault: " in text.stdout
    assert "r3c1 total dead" in text.stdout and "r0c0 rigid+total stuck" in text.stdout


def test_analyze_and_info_give_each_taxels_health_over_a_log(tmp_path):
    log = tmp_path / "faulty.mcap"
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "45", "15", "--duration", "12",
                   "--out", str(log), "--fault", "dead:3,3", "--fault", "gain=1.3:10,3,rigid",
                   "--fault", "noisy:8,6,total+4", timeout=180)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(palpate("analyze", str(log), "--json", timeout=180).stdout)
    health = {t["name"]: t for t in result["health"]["taxels_at_fault"]}
    assert set(health) == {"r3c3", "r10c3", "r8c6"}
    assert health["r3c3"]["faults"] == ["dead"] and health["r3c3"]["films"] == ["rigid", "total"]
    assert health["r10c3"]["state"] == "gain moved" and health["r10c3"]["films"] == ["rigid"]
    assert health["r8c6"]["first_fault_s"] >= 4.0  # never before its onset
    by_taxel = {(t["row"], t["col"]): t for t in result["taxels"]}
    for r, c in ((3, 3), (10, 3), (8, 6)):
        t = by_taxel[(r, c)]  # counted nowhere: no modulus, no class
        assert t["flag"] == "sensor fault" and t["modulus_kpa"] is None and t["class"] is None
    assert all(t["health"]["state"] == "ok" for k, t in by_taxel.items() if k not in ((3, 3), (10, 3), (8, 6)))
    edges = [a for a in result["alerts"] if a["kind"] == "taxel_fault"]
    assert edges and {tuple(x) for a in edges for x in a["taxels"]} == {(3, 3), (10, 3), (8, 6)}
    info = json.loads(palpate("info", str(log), "--json").stdout)["health"]
    assert {t["name"]: t["fault"] for t in info["taxels"]} == {"r3c3": "dead", "r10c3": "gain moved",
                                                                "r8c6": "noisy"}
    assert [x["name"] for x in info["injected"]] == ["r3c3", "r10c3", "r8c6"]
    text = palpate("analyze", str(log), timeout=180).stdout
    assert "sensor health: 3 taxels at fault, masked: r3c3 rigid+total dead" in text
    with open_recording(log) as rec:  # what the log itself recorded: the alert's edges
        assert any(e.kind == "alert" and e.data["alert"] == "taxel_fault" for e in rec.events)


def test_each_sensors_history_in_the_library_after_several_sessions(tmp_path):
    faults = (("dead:3,3",), ("dead:3,3", "gain=1.3:10,3,rigid"), ())
    for i, fault in enumerate(faults):
        args = [a for f in fault for a in ("--fault", f)]
        proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "45", "15", "--duration", "4",
                       "--seed", str(i), "--out", str(tmp_path / f"s{i}.mcap"), *args, timeout=180)
        assert proc.returncode == 0, proc.stderr
    out = palpate("library", "devices", "--json")
    assert out.returncode == 0, out.stderr
    (device,) = json.loads(out.stdout)["devices"]
    assert device["device_id"] == "palpate-16x8-default-sn13" and device["sessions"] == 3
    (cal,) = device["calibrations"]
    assert cal["sessions"] == 3 and len(cal["sha256"]) == 64
    assert [sorted(s["taxels"].items()) for s in device["faults"]] == [
        [("r3c3", "dead")], [("r10c3", "gain moved"), ("r3c3", "dead")]]
    assert device["taxels_at_fault"] == {"r3c3": 2, "r10c3": 1}
    text = palpate("library", "devices").stdout
    assert "palpate-16x8-default-sn13: 16x8 at 1000 Hz, 3 session(s)" in text
    assert "taxel faults in 2 session(s): r3c3 in 2, r10c3 in 1" in text


def _red_pixels(png) -> int:
    """Pixels of the hatching's red in the 3D view of a 1280 x 800 window screenshot."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(str(png))[..., :3] * 255).astype(int)
    view = img[0:595, 323:955]
    return int(((view[..., 0] > 220) & (view[..., 1] < 70) & (view[..., 2] < 70)).sum())


def test_masked_taxels_are_hatched_in_a_real_screenshot(tmp_path):
    shots = {}
    for name, faults in (("faulty", ("--fault", "dead:3,3", "--fault", "dead:12,5,total")), ("clean", ())):
        log = tmp_path / f"{name}.mcap"
        assert palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "45", "15", "--duration", "8",
                       "--out", str(log), *faults, timeout=180).returncode == 0
        shots[name] = tmp_path / f"{name}.png"
        proc = palpate("screenshot", "--source", f"log:{log}", "--after", "5", "--camera", "top",
                       "--out", str(shots[name]), timeout=180)
        assert proc.returncode == 0, proc.stderr[-2000:]
    assert _red_pixels(shots["faulty"]) > 300  # two hatched taxels (about 400 px each at this size)
    assert _red_pixels(shots["clean"]) < 20
