"""OpenIGTLink (docs/igtl.md): the wire format, written in the project (``framing``)."""

from devices.igtl.framing import (
    HEADER_SIZE,
    Header,
    IgtlFormatError,
    MessageReader,
    crc64,
    image_body,
    pack_message,
    sensor_body,
    sensor_unit,
    string_body,
    timestamp_field,
    unpack_header,
)

__all__ = ["HEADER_SIZE", "Header", "IgtlFormatError", "MessageReader", "crc64", "image_body",
           "pack_message", "sensor_body", "sensor_unit", "string_body", "timestamp_field",
           "unpack_header"]
