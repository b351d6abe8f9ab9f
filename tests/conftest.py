"""Shared test options: hardware tests are opt-in behind --device-port; a private data directory."""

import os
import subprocess
import uuid
from pathlib import Path

import pytest

# Lab Streaming Layer stays on loopback in every test (and in every subprocess a
# test starts): liblsl reads this file when it is first used.
LSL_LOOPBACK_CFG = Path(__file__).resolve().parents[1] / ".ci" / "lsl-loopback.cfg"
os.environ["LSLAPICFG"] = str(LSL_LOOPBACK_CFG)


@pytest.fixture(scope="session", autouse=True)
def _private_user_data_for_the_session(tmp_path_factory):
    """Module- and session-scoped fixtures that run ``palpate`` (before any test's own directory
    is set) never write into the developer's library either."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_DATA_HOME", str(tmp_path_factory.mktemp("xdg-data-session")))
        mp.delenv("PALPATE_LIBRARY", raising=False)
        yield


@pytest.fixture(autouse=True)
def _private_user_data(tmp_path_factory, monkeypatch):
    """Every test (and every ``palpate`` it runs) gets its own user data directory.

    So the library that simulate/record add to, and default recording paths,
    never touch the developer's own (``XDG_DATA_HOME`` is what platformdirs reads).
    """
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path_factory.mktemp("xdg-data")))
    monkeypatch.delenv("PALPATE_LIBRARY", raising=False)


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


@pytest.fixture
def stream_name(request) -> str:
    """A stream name no other test run on this machine uses (LSL sees every process here)."""
    base = "".join(ch if ch.isalnum() else "-" for ch in request.node.name[:40])
    return f"{base}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def stop_procs():
    """Processes a test started; ended (by their own handle) when it finishes."""
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(10)
