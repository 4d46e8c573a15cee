"""Small helpers shared by the tests."""
from __future__ import annotations

from pathlib import Path

import pytest

from rigraph.node import Context, Inputs
from rigraph.plugs import REQUIRED

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT.parent / "shared" / "models"


def needs_models():
    """Skip marker for tests that read the real characters in ../shared/models."""
    return pytest.mark.skipif(not MODELS.is_dir(), reason=f"real characters not found at {MODELS}")


def run_node(node_type, frame: float = 1.0, fps: float = 24.0, **values):
    """Compute one node outside a graph: its defaults, overridden by ``values``."""
    inputs = Inputs()
    for name, plug in node_type.inputs.items():
        if name in values:
            inputs[name] = plug.validate(values[name]) if plug.settable else values[name]
        elif plug.default is not REQUIRED:
            inputs[name] = plug.default
        else:
            raise TypeError(f"{node_type.type_name}.{name} is required")
    inputs["context"] = Context(frame, fps)
    return node_type(node_type.type_name).compute(inputs)
