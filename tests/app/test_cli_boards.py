"""Boards described by a device file, as a lab engineer meets them: probe, --sniff, record, emulate.

The boards are ``tests/board_emulator.py``'s, written apart from Palpate, on real
ptys; every command is the real command line in its own process.
"""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from devices.log import open_recording
from tests import board_emulator as board

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "app", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


CSV = '[wire]\nformat = "text"\nline_ending = "crlf"\ndelimiter = ","\n'


def write_device(path, rows, cols, films, rate, wire):
    path.write_text(board.device_file_text(rows, cols, films, rate, wire))
    return path


def test_probe_finds_a_wrong_device_file_out_in_its_first_line(tmp_path):
    """The board prints 16 x 8 x 2 = 256 values a line; the file says 15 x 8 x 2 = 240."""
    link = str(tmp_path / "board")
    wrong = write_device(tmp_path / "wrong.toml", 15, 8, 2, 100.0, CSV)
    right = write_device(tmp_path / "right.toml", 16, 8, 2, 100.0, CSV)
    with board.Board(link, "csv_line", 256, 100.0):
        bad = palpate("probe", "--port", link, "--device-file", wrong, "--duration", "1.5")
        bad_json = palpate("probe", "--port", link, "--device-file", wrong, "--duration", "1", "--json")
        good = palpate("probe", "--port", link, "--device-file", right, "--duration", "1.5")
    assert bad.returncode == 1, bad.stdout + bad.stderr
    first = bad.stdout.splitlines()[0]
    assert first.startswith(f"port {link}: NOT streaming") and "nothing parsed:" in first
    assert "256 values, expected 240" in first, first
    assert "rejected line " in bad.stdout and "Traceback" not in bad.stderr
    report = json.loads(bad_json.stdout)
    assert report["frames"] == 0 and report["parsed"]["rejected"] >= 50 and report["wire"] == "text"
    assert report["parsed"]["first_rejects"][0].split(": ")[1] == "256 values, expected 240"
    assert good.returncode == 0, good.stdout + good.stderr
    assert good.stdout.splitlines()[0] == f"port {link}: OK, streaming"
    assert "(device file " in good.stdout and "text board" in good.stdout
    assert "corrupt 0, dropped 0" in good.stdout and ", 0 rejected" in good.stdout


def test_a_device_file_with_a_bad_key_is_one_line(tmp_path):
    path = write_device(tmp_path / "b.toml", 2, 2, 2, 100.0, '[wire]\nformat = "text"\ndelimeter = ","\n')
    r = palpate("probe", "--port", str(tmp_path / "none"), "--device-file", path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "key 'wire.delimeter' is not known ([wire] of a text board takes" in r.stderr


SNIFFED = {  # name: board format, rows, cols, films, rate, what the section must say
    "csv lines": ("csv_line", 4, 4, 2, 100.0, {"format": "text", "delimiter": ",", "line_ending": "crlf",
                                               "values_per_line": 32, "number": "integer"}),
    "a 15x14 matrix, a line per row": ("matrix_rows:14", 15, 14, 1, 40.0,
                                       {"format": "text", "frame_marker": "frame", "lines_per_frame": 15,
                                        "values_per_line": 14}),
    "NMEA-like lines": ("nmea_line", 4, 2, 2, 100.0, {"format": "text", "prefix": "$", "checksum": "xor8",
                                                      "leading": ["seq"], "values_per_line": 16}),
    "3-byte sync, big-endian uint16": ("sync3_uint16_be", 16, 16, 2, 100.0,
                                       {"format": "binary", "sync": "A5 5A 01", "value_type": "uint16",
                                        "byte_order": "big", "count": 512}),
    "a counter and CRC-16": ("seq_crc16", 8, 4, 2, 200.0,
                             {"format": "binary", "sync": "AA 55", "checksum": "crc16", "count": 64,
                              "header": [{"field": "seq", "type": "uint16"}], "value_type": "int16"}),
    "float32, a length and CRC-32": ("crc32_frame", 3, 3, 1, 100.0,
                                     {"format": "binary", "sync": "FE", "value_type": "float32", "count": 9,
                                      "header": [{"field": "length", "type": "uint32", "covers": "rest"}],
                                      "checksum": "crc32", "checksum_from": "sync"}),
}


@pytest.mark.parametrize("name", list(SNIFFED))
def test_sniff_proposes_a_wire_section_that_then_reads_the_board(tmp_path, name):
    fmt, rows, cols, films, rate, wanted = SNIFFED[name]
    link = str(tmp_path / "board")
    lo = 0 if fmt == "sync3_uint16_be" else -2000
    with board.Board(link, fmt, rows * cols * films, rate, lo=lo) as b:
        sniff = palpate("probe", "--port", link, "--sniff", "--duration", "2.5")
        assert sniff.returncode == 0, sniff.stdout + sniff.stderr
        proposal = tomllib.loads(sniff.stdout)["wire"]
        for key, value in wanted.items():
            assert proposal[key] == value, (key, sniff.stdout)
        assert f"rows x cols x films = {rows * cols * films} values per frame" in sniff.stdout
        # pasted under the board's [device], it reads the board
        device = tmp_path / "sniffed.toml"
        device.write_text(board.device_file_text(rows, cols, films, rate, "") + sniff.stdout)
        probe = palpate("probe", "--port", link, "--device-file", device, "--duration", "2", "--json")
        log = tmp_path / "board.mcap"
        rec = palpate("record", "--port", link, "--device-file", device, "--out", log, "--duration", "1.5")
    report = json.loads(probe.stdout)
    assert probe.returncode == 0 and report["ok"], probe.stdout
    assert report["corrupt"] == 0 and report["frames"] >= rate, report
    assert rec.returncode == 0, rec.stderr
    # the frames recorded are the frames the board sent, in order
    sent_ks = [k for k, _v, _d in b.frames_sent()]
    # a frame probe counts as dropped is one the board never sent: its 32 kB buffer overflowed while no
    # process had the port open (between two commands: seconds on a loaded machine), as a real board's does
    not_sent = sent_ks[-1] + 1 - len(sent_ks)
    assert report["dropped"] <= not_sent, (report, not_sent)
    sent = {tuple(board.pattern(k, rows * cols * films, lo).tolist()): k for k in sent_ks}
    with open_recording(log) as r:
        counts = np.concatenate([blk.counts for blk, _t in r.blocks()])
        assert r.info.films == films and (r.info.rows, r.info.cols) == (rows, cols)
        stats = r.stats
    numbers = [sent[tuple(c.ravel().tolist())] for c in counts]
    assert numbers == [k for k in sent_ks if numbers[0] <= k <= numbers[-1]], (stats, rec.stdout)
    assert len(numbers) >= rate and stats.corrupt == 0


def test_sniff_recognises_protocol_v1_and_says_nothing_arrived_from_a_silent_port(tmp_path):
    link = tmp_path / "sensor"
    emu = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", link, "--synthetic", "--rows", "4",
                            "--cols", "4", "--duration", "20"], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert emu.stdout.readline().startswith("palpate emulate: ")
        assert emu.stdout.readline().startswith("palpate emulate: streaming")
        r = palpate("probe", "--port", link, "--sniff", "--duration", "1")
    finally:
        emu.terminate()
        emu.communicate(timeout=30)
    assert r.returncode == 0 and 'format = "palpate-v1"' in r.stdout and "describes itself" in r.stdout
    quiet = tmp_path / "quiet"
    with board.Board(str(quiet), "csv_line", 4, 0.001):  # a board that sends nothing
        r = palpate("probe", "--port", quiet, "--sniff", "--duration", "0.5")
    assert r.returncode == 1 and "nothing arrived" in r.stderr and r.stderr.count("\n") == 1


def test_emulate_sends_what_a_device_file_describes(tmp_path):
    wire = '[wire]\nformat = "binary"\nsync = "AA 55"\nheader = [{field = "seq", type = "uint16"}]\nchecksum = "crc32"\n'
    device = write_device(tmp_path / "board.toml", 6, 5, 1, 250.0, wire)
    link = tmp_path / "board"
    emu = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", link, "--device-file", device,
                            "--fault", "bitflip=1@0.2", "--duration", "30"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert emu.stdout.readline().startswith(f"palpate emulate: the board of {device} on {link}")
        line = emu.stdout.readline()
        assert line.startswith("palpate emulate: streaming simulated liver-with-tumour"), line
        assert "as a binary board (6x5, 1 film (force only), 250 Hz)" in line
        r = palpate("probe", "--port", link, "--device-file", device, "--duration", "2", "--json")
    finally:
        emu.terminate()
        emu.communicate(timeout=30)
    report = json.loads(r.stdout)
    assert r.returncode == 0 and report["ok"] and report["device"]["films"] == 1, report
    assert report["corrupt"] >= 3 and report["dropped"] >= 3 and report["dropped_inferred"] == 0, report
    assert 240 < report["device_rate_hz"] <= 250.01


@pytest.mark.parametrize("args, needle", [
    (["--rows", "4"], "--rows: the device file"),
    (["--fault", "status=1"], "--fault status: "),
])
def test_emulate_refuses_what_a_device_file_rules_out(tmp_path, args, needle):
    device = write_device(tmp_path / "board.toml", 2, 2, 2, 100.0, CSV)
    r = palpate("emulate", "--link", tmp_path / "x", "--device-file", device, "--duration", "1", *args)
    assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_probe_counts_and_shows_silent_zeros(tmp_path):
    """A board whose ADC reads nothing sends well-formed lines of zeros: nothing is rejected, and the probe
    says so in a line of its own."""
    link = str(tmp_path / "board")
    device = write_device(tmp_path / "b.toml", 4, 4, 2, 100.0, CSV)
    with board.Board(link, "csv_line", 32, 100.0, lo=0, span=1):  # every value 0
        r = palpate("probe", "--port", link, "--device-file", device, "--duration", "3")
        js = palpate("probe", "--port", link, "--device-file", device, "--duration", "3", "--json")
    assert r.returncode == 0, r.stdout + r.stderr  # streaming: well-formed frames
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("silent zeros:"))
    assert "frames were all zeros; 32 channels stuck at one value: r0c0 rigid, r0c0 total" in line
    report = json.loads(js.stdout)
    assert report["zero_frames"] == report["frames"] > 200 and report["stuck_channels"] == 32
    assert report["corrupt"] == 0
