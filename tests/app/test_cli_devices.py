"""``palpate devices``, ``probe`` and ``emulate`` as a user runs them: real subprocesses, real ptys."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

PROBE_KEYS = {
    "port", "duration_s", "ok", "state", "device", "frame_rate_hz", "device_rate_hz", "frames", "corrupt", "dropped",
    "reconnects", "skipped_before_hello", "unread_at_reconnect", "state_changes", "status_messages",
    "device_file", "wire", "dropped_inferred", "zero_frames", "stuck_channels", "stuck", "parsed", "taxel_health",
}


def palpate(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=timeout)


def start_emulator(link, *args, streaming=True):
    """An emulator with its link made and (``streaming``) sending: it says so on its second line."""
    proc = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", link, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not os.path.islink(link):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "emulator did not create its link"
        time.sleep(0.05)
    if streaming:
        assert proc.stdout.readline().startswith("palpate emulate: ")  # the link
        assert proc.stdout.readline().startswith("palpate emulate: streaming"), "emulator did not stream"
    return proc


def stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_devices_lists_ports_as_json():
    proc = palpate("devices", "--json")
    assert proc.returncode == 0, proc.stderr
    ports = json.loads(proc.stdout)["ports"]
    for p in ports:
        assert set(p) == {"port", "description", "hwid"}


def test_probe_missing_port_is_one_line_exit_2(tmp_path):
    missing = str(tmp_path / "no-sensor-here")
    proc = palpate("probe", "--port", missing, "--duration", "1")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and missing in lines[0] and "Traceback" not in proc.stderr


def _has_open(pid: int, path: str) -> bool:
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except FileNotFoundError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == path:
                return True
        except OSError:
            pass
    return False


def test_probe_reports_an_emulated_sensor_through_a_replug(tmp_path):
    from devices.emulator import Emulator, Fault, SyntheticGenerator, default_info

    link = str(tmp_path / "sensor")
    with Emulator(link, SyntheticGenerator(default_info(4, 3, 500.0))) as emu:
        probe = subprocess.Popen([sys.executable, "-m", "app", "probe", "--port", link, "--duration", "6",
                                  "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while not _has_open(probe.pid, emu.slave_path):  # unplug only once the probe is listening
            assert probe.poll() is None, probe.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.02)
        time.sleep(1.2)  # past the emulator's next HELLO (every 0.5 s): the probe is streaming
        emu.inject(Fault("disconnect", 0.4))
        out, err = probe.communicate(timeout=60)
    assert probe.returncode == 0, out + err
    report = json.loads(out)
    assert set(report) == PROBE_KEYS
    assert report["ok"] is True and report["state"] == "streaming" and report["port"] == link
    assert report["device"] == {
        "rows": 4, "cols": 3, "films": 2, "sample_rate_hz": 500.0,
        "volts_per_count": [5 / 32768, 5 / 32768], "pitch_mm": 2.5, "device_id": "palpate-emulator",
    }
    assert report["frames"] > 300
    assert 100 < report["frame_rate_hz"] < 550  # by arrival: 500 Hz less the time unplugged
    assert 475 < report["device_rate_hz"] <= 500.01  # by the device's clock, which restarts on the replug
    assert report["reconnects"] == 1
    states = [c["state"] for c in report["state_changes"]]
    assert states[:2] == ["connecting", "streaming"]
    i = states.index("disconnected")
    assert states[i:i + 3] == ["disconnected", "connecting", "streaming"]
    times = [c["t_s"] for c in report["state_changes"]]
    assert times == sorted(times)
    assert all(isinstance(c["reason"], str) for c in report["state_changes"])
    # what the reconnect did not read is counted, with its reason on the state change: the packets
    # the emulator sent into the new pty before the probe reopened it (its backoff, up to 0.5 s)
    assert report["unread_at_reconnect"] > 0
    rejoined = report["state_changes"][i + 2]["reason"]
    assert f"not read: {report['unread_at_reconnect']} packets" in rejoined, rejoined


def test_emulate_runs_until_ctrl_c_and_removes_its_link(tmp_path):
    link = str(tmp_path / "sensor")
    emu = start_emulator(link, "--rows", "3", "--cols", "2", streaming=False)
    assert f"3x2 at 1000 Hz on {link} -> /dev/pts/" in emu.stdout.readline()
    assert emu.stdout.readline().startswith("palpate emulate: streaming simulated liver-with-tumour at (45, 15) mm")
    assert stop(emu) == 130
    assert not os.path.lexists(link)
    err = emu.stderr.read()
    assert "palpate emulate: sent " in err and "palpate emulate: interrupted" in err, err


def test_emulate_killed_with_sigterm_while_streaming_removes_its_link(tmp_path):
    link = str(tmp_path / "sensor")
    emu = start_emulator(link, "--rows", "2", "--cols", "2")
    emu.send_signal(signal.SIGTERM)
    assert emu.wait(timeout=10) == 130
    assert not os.path.lexists(link)


@pytest.mark.parametrize(("signum", "after_s"), [(signal.SIGTERM, 0.0), (signal.SIGINT, 0.15),
                                                 (signal.SIGTERM, 0.4), (signal.SIGINT, 0.8)])
def test_emulate_signalled_while_it_starts_removes_its_link_and_exits_130(tmp_path, signum, after_s):
    """From the link's first moment, through the imports and the simulator's build: a signal
    raised as KeyboardInterrupt inside numpy's import made CPython exit -2 although caught."""
    link = str(tmp_path / "sensor")
    emu = start_emulator(link, "--rows", "2", "--cols", "2", streaming=False)
    time.sleep(after_s)
    emu.send_signal(signum)
    assert emu.wait(timeout=10) == 130
    assert not os.path.lexists(link)
    err = emu.stderr.read()
    assert err.strip().splitlines()[-1] == "palpate emulate: interrupted" and "Traceback" not in err, err


def test_probe_text_report_and_status(tmp_path):
    link = str(tmp_path / "sensor")
    emu = start_emulator(link, "--rows", "2", "--cols", "2", "--rate", "200", "--fault", "status=3@0.5")
    try:
        proc = palpate("probe", "--port", link, "--duration", "1.5")
    finally:
        assert stop(emu) == 130
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert f"port {link}: OK, streaming" in out
    assert "2x2 taxels, 200 Hz" in out and "STATUS 3: low supply" in out
    by_clock = re.search(r"frames \d+ in [\d.]+ s \(([\d.]+) Hz by the device's clock, ([\d.]+) Hz as they arrived\)", out)
    assert by_clock and 190 < float(by_clock[1]) <= 200.01, out


def test_probe_of_a_silent_port_exits_1(tmp_path):
    master, slave = os.openpty()
    link = str(tmp_path / "silent")
    os.symlink(os.ttyname(slave), link)
    try:
        proc = palpate("probe", "--port", link, "--duration", "0.6", "--json")
    finally:
        os.close(master)
        os.close(slave)
    assert proc.returncode == 1
    report = json.loads(proc.stdout)
    assert report["ok"] is False and report["device"] is None and report["state"] == "stalled"
    assert report["frames"] == 0


@pytest.mark.parametrize("args, needle", [
    (["--fault", "wobble"], "--fault"),
    (["--rows", "65"], "rows"),
    (["--rate", "0"], "--rate"),
    (["--tissue", "no-such-tissue"], "no-such-tissue"),
    (["--fault", "garbage=100000000000"], "--fault"),
    (["--fault", "status=70000"], "--fault"),
    (["--seed", "-1"], "--seed"),
])
def test_emulate_user_errors_are_one_line_exit_2(tmp_path, args, needle):
    proc = palpate("emulate", "--link", str(tmp_path / "x"), "--duration", "1", *args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_probe_of_a_clean_emulator_loses_nothing_and_reports_frames_before_hello_apart(tmp_path):
    link = str(tmp_path / "sensor")
    emu = start_emulator(link)  # the default 16 x 8 at 1 kHz, no faults
    try:
        time.sleep(0.3)  # the probe joins a stream already running: frames before its first HELLO
        proc = palpate("probe", "--port", link, "--duration", "2", "--json")
    finally:
        assert stop(emu) == 130
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["ok"] and report["frames"] > 500
    assert report["corrupt"] == 0 and report["dropped"] == 0
    assert report["skipped_before_hello"] >= 0


def test_emulate_makes_its_link_before_it_builds_the_tissue_simulator(tmp_path):
    """The port exists while the simulator is still being built: a source opens it and waits for
    the first HELLO instead of failing with 'not found'."""
    from devices.serial_source import SerialSource
    from devices.types import SourceState

    link = str(tmp_path / "sensor")
    emu = start_emulator(link, "--tissue", "liver-with-tumour", streaming=False)
    src = SerialSource(link)
    try:
        src.start()  # raises DeviceError if the link were not there yet
        deadline = time.monotonic() + 120  # the simulator takes seconds to build, more under load
        frames = 0
        while frames < 500 and time.monotonic() < deadline:
            block = src.read(0.1)
            frames += 0 if block is None else len(block)
        states = [c.state for c in src.state_changes()]
        stats = src.stats
    finally:
        src.stop()
        assert stop(emu) == 130
    assert frames >= 500 and states[0] is SourceState.CONNECTING and SourceState.STREAMING in states
    assert stats.corrupt == 0 and stats.dropped == 0 and stats.reconnects == 0
