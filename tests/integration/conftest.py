"""Shared helpers for the client-library tests: load an example from examples/clients/."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def client_example():
    """`client_example("skrl_ppo")` imports examples/clients/skrl_ppo.py (the code the docs show)."""

    def load(name: str):
        spec = importlib.util.spec_from_file_location(f"client_{name}", ROOT / "examples" / "clients" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
