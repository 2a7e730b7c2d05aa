"""Every example in examples/ (rendering aside) runs headless and does what it says."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.integration
def test_hover_reaches_the_target():
    pos = load("hover").main(duration=3.0)
    np.testing.assert_allclose(pos, [0.1, 0.1, 0.1], atol=0.05)


@pytest.mark.integration
def test_attitude_spiral_climbs():
    pos = load("attitude").main(duration=2.0)
    assert np.all(np.isfinite(pos))
    assert 0.2 < pos[2] < 0.6  # the reference climbs to 0.4 m in 2 s


@pytest.mark.integration
def test_gradient_descent_lowers_the_cost():
    module = load("gradient")
    cmd, final = module.main(iterations=3)
    _, start = module.main(iterations=0)
    assert final < start
    assert float(cmd[0, 0, 3]) > 0.3378  # the thrust rose above its 5 % over hover start
