"""One description of a device: every form (HELLO, log metadata, LSL desc, JSON) from one field table."""

import dataclasses
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices import device_codec
from devices.errors import FileFormatError, InvalidValueError
from devices.log.format import device_from_metadata, device_metadata
from devices.protocol import ProtocolError, StreamDecoder, encode_hello, hello_payload, parse_hello
from devices.types import DeviceInfo


def f32(lo, hi):
    return st.floats(lo, hi, width=32, exclude_min=True)


@st.composite
def infos(draw):
    films = draw(st.sampled_from((1, 2)))
    return DeviceInfo(draw(st.integers(1, 64)), draw(st.integers(1, 64)), draw(f32(1, 10000)),
                      tuple(draw(f32(0, 1e3)) for _ in range(films)), draw(f32(0, 100)),
                      draw(st.text(max_size=16).filter(lambda t: t == t.strip())), films)


def test_the_table_names_every_field_of_the_device_once():
    """A new DeviceInfo field that the table lacks fails here: it would travel nowhere."""
    assert sorted(device_codec.FIELD_NAMES) == sorted(f.name for f in dataclasses.fields(DeviceInfo))
    hello = [n for n in device_codec.HELLO_LAYOUT if n != device_codec.FLAGS]
    assert sorted(hello) == sorted(device_codec.FIELD_NAMES)


@settings(max_examples=80, deadline=None)
@given(info=infos())
def test_every_form_round_trips_exactly(info):
    assert device_codec.from_text(device_codec.to_text(info)) == info
    assert device_codec.from_json(json.loads(json.dumps(device_codec.to_json(info)))) == info
    assert device_from_metadata(device_metadata(info)) == info
    assert parse_hello(hello_payload(info)) == info
    events = StreamDecoder(synced=True).feed(encode_hello(info, 0, 0), 0.0)
    assert events == [info]


def test_a_force_only_device_says_so_in_every_form():
    info = DeviceInfo(4, 3, 100.0, (1e-3,), 2.0, "pressure-pad", films=1)
    assert info.force_only and info.shape == (4, 3, 1) and info.film_names == ("force",)
    text = device_codec.to_text(info)
    assert text["films"] == "1" and text["volts_per_count_force"] == "0.001"
    assert "volts_per_count_rigid" not in text
    assert device_codec.to_json(info)["films"] == 1
    assert hello_payload(info)[2] == 1  # the HELLO's channels byte
    assert "force only" in device_codec.films_text(device_codec.to_json(info))


def test_a_log_written_before_films_existed_still_reads():
    old = {"rows": "2", "cols": "3", "channels": "2", "sample_rate_hz": "500.0",
           "volts_per_count": "[1e-06, 1e-05]", "pitch_mm": "1.5", "device_id": "old"}
    assert device_from_metadata(old) == DeviceInfo(2, 3, 500.0, (1e-6, 1e-5), 1.5, "old")


@pytest.mark.parametrize("change, needle", [
    ({"rows": "sixteen"}, "x/rows = 'sixteen' is not a whole number"),
    ({"films": "3"}, "x/films = 3: a taxel has 1 or 2 films"),
    ({"volts_per_count_total": None}, "x/volts_per_count_total is missing"),
    ({"pitch_mm": "nan"}, "x/pitch_mm = 'nan' is not finite"),
    ({"sample_rate_hz": "0.5"}, "x/sample_rate_hz must be in 1..10000"),
])
def test_a_bad_text_description_is_one_line_naming_the_key(change, needle):
    text = device_codec.to_text(DeviceInfo(2, 3, 500.0, (1e-6, 1e-5), 1.5, "d"))
    for key, value in change.items():
        if value is None:
            del text[key]
        else:
            text[key] = value
    with pytest.raises(InvalidValueError) as exc:
        device_codec.from_text(text, prefix="x/")
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(FileFormatError, match="device metadata is malformed"):
        device_from_metadata(text)


def test_a_hello_of_three_films_is_corrupt():
    payload = bytearray(hello_payload(DeviceInfo(2, 2, 100.0, (1.0, 1.0), 1.0)))
    payload[2] = 3
    with pytest.raises(ProtocolError, match="channels 3, expected 1 or 2"):
        parse_hello(bytes(payload))
