"""One contract over every registered node type: documented, versioned, sane defaults."""
import pytest

import tests.engine_nodes  # noqa: F401  (registered first, so every worker collects the same types)
from rigraph.plugs import REQUIRED
from rigraph.registry import composite_types, node_types

TYPES = node_types()


def test_the_built_in_library_is_registered_through_its_entry_point():
    import importlib.metadata

    groups = {ep.value for ep in importlib.metadata.entry_points(group="rigraph.nodes")}
    assert "nodes" in groups
    assert any(cls.__module__.startswith("nodes.") for cls in TYPES.values())


@pytest.mark.parametrize("type_name", sorted(TYPES))
def test_node_type_is_documented_and_its_defaults_are_valid(type_name):
    cls = TYPES[type_name]
    assert cls.type_name == type_name and isinstance(cls.version, int) and cls.version >= 1
    assert (cls.__doc__ or "").strip(), f"{type_name} has no docstring"
    assert cls.outputs, f"{type_name} has no outputs"
    for name, plug in {**cls.inputs, **cls.outputs}.items():
        assert plug.doc and len(plug.doc) > 3, f"{type_name}.{name} has no doc"
    for name, plug in cls.inputs.items():
        if plug.default is not REQUIRED and plug.settable and plug.default is not None:
            plug.validate(plug.default)  # raises ValueError when a default breaks its own bounds
    if cls.stateful:
        import inspect

        assert len(inspect.signature(cls.compute).parameters) == 3, f"{type_name}.compute(self, i, previous)"


@pytest.mark.parametrize("type_name", sorted(composite_types()))
def test_composite_entry_types_are_documented(type_name):
    composite = composite_types()[type_name]
    assert composite.doc.strip()
    for name, plug in {**composite.inputs, **composite.params}.items():
        assert plug.doc, f"{type_name}.{name} has no doc"
