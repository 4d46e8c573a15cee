"""Property-based tests (hypothesis) of the engine's invariants."""
import math

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rigraph
import tests.engine_nodes  # noqa: F401
from rigraph import Animated, Graph, GraphError, RigFileError

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

keys = st.lists(st.tuples(st.integers(-50, 50), st.floats(-1e3, 1e3)), min_size=1, max_size=8,
                unique_by=lambda k: k[0]).map(lambda ks: sorted([list(k) for k in ks]))


@FAST
@given(keys, st.sampled_from(["linear", "smooth", "step"]), st.floats(-80, 80))
def test_keyframed_values_stay_within_the_keyed_range(keyed, interpolation, frame):
    """Values are validated at their keys only, so interpolation must never leave their range."""
    value = Animated(keyed, interpolation)(frame)
    values = [v for _, v in keyed]
    assert min(values) - 1e-9 * (1 + abs(min(values))) <= value <= max(values) + 1e-9 * (1 + abs(max(values)))
    for key_frame, key_value in keyed:
        assert math.isclose(Animated(keyed, interpolation)(key_frame), key_value, rel_tol=1e-12, abs_tol=1e-12)


def reference_values(edges, constants):
    """Each node's value computed from scratch: out = a + b, a and b connected or constant."""
    values = {}
    for name in sorted(constants):
        a, b = constants[name]
        for plug in ("a", "b"):
            source = edges.get((name, plug))
            if source is not None:
                if plug == "a":
                    a = values[source]
                else:
                    b = values[source]
        values[name] = a + b
    return values


edit = st.tuples(st.sampled_from(["set", "connect", "disconnect"]), st.integers(0, 7), st.integers(0, 7),
                 st.sampled_from(["a", "b"]), st.integers(-5, 5))


@FAST
@given(st.lists(edit, min_size=1, max_size=25))
def test_incremental_evaluation_always_equals_evaluation_from_scratch(edits):
    """After any sequence of edits, cached results equal a fresh computation (no stale cache)."""
    names = [f"n{k}" for k in range(8)]
    graph = Graph()
    constants = {name: [0.0, 0.0] for name in names}
    edges = {}
    for name in names:
        graph.add_node(name, "test_add")
    for kind, i, j, plug, number in edits:
        target, source = names[max(i, j)], names[min(i, j)]  # sources come first: no cycles
        if kind == "set":
            if (target, plug) in edges:
                continue
            graph.set(f"{target}.{plug}", float(number))
            constants[target][0 if plug == "a" else 1] = float(number)
        elif kind == "connect" and source != target:
            graph.connect(f"{source}.out", f"{target}.{plug}")
            edges[(target, plug)] = source
            constants[target][0 if plug == "a" else 1] = 0.0  # a connection replaces a set value
        elif kind == "disconnect" and (target, plug) in edges:
            graph.disconnect(f"{target}.{plug}")
            del edges[(target, plug)]
        pulled = graph.pull_many([f"{name}.out" for name in names])
        assert pulled == [reference_values(edges, constants)[name] for name in names]


scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=6))
documents = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.sampled_from(["rigraph", "name", "nodes", "stacks", "outputs", "type", "params",
                                     "inputs", "mesh", "deformers", "methods", "keys", "fps", "frames", "x"]),
                    inner, max_size=5)), max_leaves=20)


@FAST
@given(documents)
def test_any_document_either_loads_or_reports_problems(document):
    """No input makes the loader fail with anything but a RigFileError of located problems."""
    if isinstance(document, dict):
        document.setdefault("rigraph", 1)
    text = yaml.safe_dump(document)
    try:
        rigraph.loads(text, filename="fuzz.yaml")
    except RigFileError as error:
        assert error.problems and all(str(p).startswith("fuzz.yaml") for p in error.problems)


@FAST
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 5)), max_size=20))
def test_connections_never_make_a_cycle(pairs):
    graph = Graph()
    for k in range(6):
        graph.add_node(f"n{k}", "test_add")
    for source, target in pairs:
        try:
            graph.connect(f"n{source}.out", f"n{target}.a")
        except GraphError as error:
            assert "cycle" in str(error)
    order = graph.topological_order()
    position = {name: k for k, name in enumerate(order)}
    assert all(position[s.split(".")[0]] < position[t.split(".")[0]] for s, t in graph.connections())
    assert np.isfinite(graph.pull("n5.out"))
