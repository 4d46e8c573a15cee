"""A third party's node type arrives through the entry-point group, with no change to rigraph."""
import subprocess
import sys
import textwrap

PACKAGE = {
    "pyproject.toml": textwrap.dedent("""\
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "rigraph-tiny-plugin"
        version = "0.0.1"

        [project.entry-points."rigraph.nodes"]
        tiny = "tiny_plugin"
        """),
    "tiny_plugin.py": textwrap.dedent("""\
        from rigraph import In, Node, Out, register_node

        @register_node("tiny_double", version=3)
        class TinyDouble(Node):
            \"\"\"Twice its input.\"\"\"
            x = In(float, default=1.0, doc="The value to double.")
            out = Out(float, doc="2 x.")

            def compute(self, i):
                return {"out": 2.0 * i.x}
        """),
}

RIG = "rigraph: 1\nname: tiny\nnodes:\n  d: {type: tiny_double, params: {x: 21}}\noutputs: {answer: d.out}\n"


def test_an_installed_plugin_package_adds_a_node_type(tmp_path):
    source = tmp_path / "src"
    source.mkdir()
    for name, text in PACKAGE.items():
        (source / name).write_text(text)
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), str(source)], check=True)
    (tmp_path / "tiny.yaml").write_text(RIG)
    script = ("import sys, rigraph; rig = rigraph.load(sys.argv[1]); "
              "print(rig.evaluate()['answer'], rigraph.get_node_type('tiny_double').version)")
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    result = subprocess.run([sys.executable, "-c", script, str(tmp_path / "tiny.yaml")],
                            capture_output=True, text=True, env=env, check=True)
    assert result.stdout.split() == ["42.0", "3"]
    listed = subprocess.run([sys.executable, "-m", "rigraph", "nodes", "tiny_double"],
                            capture_output=True, text=True, env=env, check=True)
    assert "The value to double." in listed.stdout


def test_the_example_resculpt_method_package_works_from_a_rig_file():
    """examples/rigraph-noise-method, installed by `make`, adds curve_noise through its entry point."""
    from pathlib import Path

    import numpy as np

    import rigraph

    root = Path(__file__).resolve().parent.parent
    assert rigraph.get_node_type("curve_noise").__module__ == "rigraph_noise_method"
    rig = rigraph.load(root / "examples" / "rigraph-noise-method" / "example.yaml")
    first, later = rig.evaluate(1)["mesh"].points, rig.evaluate(12)["mesh"].points
    rest = rig.pull("tube.mesh").points
    assert np.abs(later - first).max() > 1e-4 and np.abs(later - rest).max() > 1e-4
