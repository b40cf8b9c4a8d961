"""Shared fixtures: the installed configuration, loaded once."""
import pytest

from excavator_control.config import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config()
