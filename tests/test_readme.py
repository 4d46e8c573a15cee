"""The README's Python examples run as written."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def python_blocks():
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_api_example_runs(tmp_path, monkeypatch):
    api = next(block for block in python_blocks() if "rigraph.load(" in block)
    monkeypatch.chdir(ROOT)
    api = api.replace('rig.save("edited.yaml")', f'rig.save({str(tmp_path / "edited.yaml")!r})')
    namespace = {}
    exec(compile(api, "README.md", "exec"), namespace)
    rig = namespace["rig"]
    assert rig.compute_counts()["bicep/bind"] == 2  # the falloff_distance edit re-bound once
    import rigraph

    again = rigraph.load(tmp_path / "edited.yaml")
    assert again.get("bicep.falloff_distance") == 0.2 and again.get("skin.method") == "dual_quaternion"


def test_the_node_example_registers_and_computes():
    example = next(block for block in python_blocks() if "@register_node" in block)
    namespace = {}
    exec(compile(example, "README.md", "exec"), namespace)
    from nodes.values import Curve
    from tests.helpers import run_node

    curve = Curve([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    out = run_node(namespace["CurveLift"], curve=curve, height=0.5)["out"]
    assert (out.points[:, 1] == 0.5).all()


def test_the_scripting_example_runs(tmp_path):
    import subprocess
    import sys

    result = subprocess.run([sys.executable, str(ROOT / "examples" / "scripting.py"), str(tmp_path)],
                            capture_output=True, text=True, check=True)
    assert "binds computed or read from the persistent cache 1 time(s), applies computed 36" in result.stdout
    import rigraph

    assert rigraph.load(tmp_path / "arm_edited.yaml").get("bicep.volume_envelope") == 1.5
    assert (tmp_path / "arm_full_bend.obj").read_text().count("\nv ") > 1000


def test_the_rig_file_example_loads_and_evaluates(tmp_path):
    import numpy as np

    import rigraph

    text = re.findall(r"```yaml\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)[0]
    (tmp_path / "example.yaml").write_text(text)
    rig = rigraph.load(tmp_path / "example.yaml")
    bent = rig.evaluate(18)["mesh"].points
    assert np.abs(bent - rig.pull("skin.out", 18).points).max() > 1e-3  # the bicep entry does something
