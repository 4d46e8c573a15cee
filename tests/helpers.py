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


def node_inputs(node_type, frame: float = 1.0, fps: float = 24.0, **values) -> Inputs:
    """The inputs one compute of ``node_type`` sees: its defaults, overridden by ``values``
    (validated like a rig file's), and the context. Required plugs not given stay absent."""
    inputs = Inputs()
    for name, plug in node_type.inputs.items():
        if name in values:
            inputs[name] = plug.validate(values[name]) if plug.settable else values[name]
        elif plug.default is not REQUIRED:
            inputs[name] = plug.default
    inputs["context"] = Context(frame, fps)
    return inputs


def run_node(node_type, frame: float = 1.0, fps: float = 24.0, **values):
    """Compute one node outside a graph: its defaults, overridden by ``values``."""
    missing = [name for name, plug in node_type.inputs.items() if plug.required and name not in values]
    if missing:
        raise TypeError(f"{node_type.type_name}.{missing[0]} is required")
    return node_type(node_type.type_name).compute(node_inputs(node_type, frame, fps, **values))
