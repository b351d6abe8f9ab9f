"""Shared test options: hardware tests are opt-in behind --device-port."""

import pytest


def pytest_addoption(parser):
    parser.addoption("--device-port", default=None,
                     help="serial port of a real Palpate sensor; enables tests marked 'device'")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--device-port"):
        return
    skip = pytest.mark.skip(reason="needs real hardware: pass --device-port PATH")
    for item in items:
        if "device" in item.keywords:
            item.add_marker(skip)
