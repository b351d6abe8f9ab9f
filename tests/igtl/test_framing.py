"""The framing against the protocol's own numbers: CRC-64/ECMA-182's check value and the
gold-standard messages of the OpenIGTLink library's tests (Testing/igtlutil/igtl_test_data_*.h),
typed here byte for byte."""

from __future__ import annotations

import numpy as np
import pytest

from devices.igtl import (
    IgtlFormatError,
    MessageReader,
    crc64,
    pack_message,
    sensor_body,
    string_body,
)
from devices.igtl.framing import (
    UNIT_METER,
    UNIT_NEWTON,
    UNIT_SECOND,
    image_body,
    read_transform,
    sensor_unit,
    timestamp_field,
    timestamp_seconds,
    transform_body,
    unpack_header,
)
from tests.igtl.igtl_client import crc64_bitwise, parse_stream, read_image

# Testing/igtlutil/igtl_test_data_string.h: "Welcome to OpenIGTLink", device "DeviceName",
# raw timestamp 1234567892, CRC 0xcef1b42a701104d4
GOLD_STRING = bytes.fromhex(
    "0001" "535452494e47000000000000" "4465766963654e616d6500000000000000000000"
    "00000000499602d4" "000000000000001a" "cef1b42a701104d4"
    "0003" "0016" + b"Welcome to OpenIGTLink".hex())
# Testing/igtlutil/igtl_test_data_sensor.h: six float64 in m/s^2, CRC 0x637b8008662020e7
GOLD_SENSOR = bytes.fromhex(
    "0001" "53454e534f52000000000000" "4465766963654e616d6500000000000000000000"
    "00000000499602d4" "000000000000003a" "637b8008662020e7"
    "06" "00" "00443e0000000000"
    "40fe240c7ae147ae" "40c81cd6c8b43958" "40934a456d5cfaad"
    "405edd3be22e5de1" "4028b0fcb4f1e4b4" "3ff3c0ca2a5b1d5d")


def test_crc64_is_ecma_182_as_catalogued():
    # the CRC catalogues' check value of CRC-64/ECMA-182 (poly 0x42F0E1EBA9EA3693, init 0, xorout 0)
    assert crc64(b"123456789") == 0x6C40DF5F0B497347
    assert crc64(b"") == 0
    data = np.random.default_rng(3).integers(0, 256, 777, dtype=np.uint8).tobytes()
    assert crc64(data) == crc64_bitwise(data)  # table against the bit-at-a-time client's
    assert crc64(data[300:], crc64(data[:300])) == crc64(data)  # running


def test_string_message_is_the_librarys_gold_standard():
    assert len(GOLD_STRING) == 58 + 4 + 22
    ours = pack_message("STRING", "DeviceName", string_body("Welcome to OpenIGTLink"),
                        timestamp=1234567892)
    assert ours.hex() == GOLD_STRING.hex()


def test_sensor_message_is_the_librarys_gold_standard():
    unit = sensor_unit((UNIT_METER, 1), (UNIT_SECOND, -2))
    body = sensor_body([123456.78, 12345.678, 1234.5678, 123.45678, 12.345678, 1.2345678], unit)
    assert pack_message("SENSOR", "DeviceName", body, timestamp=1234567892).hex() == GOLD_SENSOR.hex()
    # newton: unit 0x0B to the first power, no prefix (unit.md's bit layout)
    assert sensor_unit((UNIT_NEWTON, 1)) == (0x0B << 54) | (1 << 50)


def test_timestamp_is_32_32_fixed_point_unix_time():
    field = timestamp_field(1_700_000_000.25)
    assert field >> 32 == 1_700_000_000 and field & 0xFFFFFFFF == 1 << 30
    assert timestamp_seconds(field) == 1_700_000_000.25
    assert timestamp_field(float("nan")) == 0


def test_image_body_read_by_the_independent_client():
    grid = np.arange(16 * 8, dtype=np.float32).reshape(16, 8)
    grid[3, 5] = np.nan
    grid[0, 0] = -np.inf
    msg = pack_message("IMAGE", "PalpateMap", image_body(grid, 2.5))
    (m,), rest = parse_stream(msg)
    assert rest == b"" and (m.type_name, m.device_name) == ("IMAGE", "PalpateMap")
    img = read_image(m.body)
    assert img.size_ijk == (8, 16, 1) and img.subvolume_size == (8, 16, 1)
    assert (img.scalar_type, img.endian, img.coordinate) == (10, 1, 1)  # float32, big, RAS
    np.testing.assert_array_equal(img.columns_ijk, np.diag([2.5, 2.5, 2.5]))
    np.testing.assert_array_equal(img.values[0], grid)  # NaN and -inf where they were


def test_reader_splits_a_stream_and_refuses_garbage():
    msgs = [pack_message("STRING", "A", string_body(f"message {i}")) for i in range(3)]
    stream = b"".join(msgs)
    reader = MessageReader()
    got = []
    for i in range(0, len(stream), 7):  # in odd pieces
        got += reader.feed(stream[i:i + 7])
    assert [h.device_name for h, _ in got] == ["A"] * 3
    assert [b for _, b in got] == [m[58:] for m in msgs]
    bad = bytearray(msgs[0])
    bad[-1] ^= 1  # one bit of the body: the CRC no longer matches
    assert MessageReader().feed(bytes(bad)) == []
    with pytest.raises(IgtlFormatError, match="version"):
        MessageReader().feed(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" + b"\0" * 40)
    with pytest.raises(IgtlFormatError, match="at most"):
        MessageReader(max_body_bytes=100).feed(pack_message("STRING", "A", string_body("x" * 200)))
    with pytest.raises(IgtlFormatError):
        unpack_header(b"\0\1" + b"\0" * 56)  # an empty type name


# Testing/igtlutil/igtl_test_data_transform.h: the columns of a rotation and a translation in mm
GOLD_TRANSFORM = bytes.fromhex(
    "0001" "5452414e53464f524d000000" "4465766963654e616d6500000000000000000000"
    "00000000499602d4" "0000000000000030" "f6dd2b8eb4df6dd2"
    "bf7473cd3e4959e6" "be63dd98be4959e6" "3e12491b3f7852d6"
    "3e63dd983f7852d6" "bdc830ae42383660" "419bc46742383660")


def test_transform_message_is_the_librarys_gold_standard():
    m = np.eye(4)
    m[:3, 0] = (-0.954892, 0.196632, -0.222525)  # i: TX, TY, TZ in the body (column by column)
    m[:3, 1] = (-0.196632, 0.142857, 0.970014)
    m[:3, 2] = (0.222525, 0.970014, -0.0977491)
    m[:3, 3] = (46.0531, 19.4709, 46.0531)
    msg = pack_message("TRANSFORM", "DeviceName", transform_body(m), timestamp=1234567892)
    assert msg.hex() == GOLD_TRANSFORM.hex()
    np.testing.assert_allclose(read_transform(GOLD_TRANSFORM[58:]), m, atol=1e-6)
    with pytest.raises(IgtlFormatError, match="48"):
        read_transform(GOLD_TRANSFORM[58:-4])
