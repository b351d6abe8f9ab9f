"""read_toml: every way a handed-in TOML file can be wrong is one line naming the file."""

import os

import pytest

from devices.errors import FileFormatError
from devices.tomlfile import read_toml


def test_reads_a_toml_file(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text('a = 1\n[b]\nc = "x"\n')
    assert read_toml(path) == {"a": 1, "b": {"c": "x"}}


@pytest.mark.parametrize("make, needle", [
    (lambda p: None, "does not exist"),
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: p.write_bytes(os.urandom(64) + b"\xff\xfe"), "not UTF-8"),
    (lambda p: p.write_text("x = [\n"), "not valid TOML"),
])
def test_bad_files_name_the_file_on_one_line(tmp_path, make, needle):
    path = tmp_path / "thing.toml"
    make(path)
    with pytest.raises(FileFormatError) as info:
        read_toml(path, "device file")
    message = str(info.value)
    assert needle in message and f"device file {path}" in message and "\n" not in message
