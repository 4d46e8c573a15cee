"""Engine overhead: one frame of a 30-node rig whose nodes do trivial work.

Compares a whole ``Rig.evaluate(frame)`` at a new frame with calling the same 30 compute
functions directly in a Python loop (the least any engine could cost). Goal: under 0.2 ms.
"""
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import rigraph  # noqa: E402
import tests.engine_nodes  # noqa: E402,F401  (trivial test node types)
from rigraph.node import Context, Inputs  # noqa: E402

NODES = 30


def rig_text(all_varying: bool) -> str:
    lines = ["rigraph: 1", "name: bench", "nodes:", "  clock: {type: test_clock}"]
    previous = "clock"
    for index in range(NODES - 1):
        source = previous if all_varying or index else "clock"
        lines.append(f"  n{index}: {{type: test_add, inputs: {{a: {source}.out}}, params: {{b: 1.0}}}}")
        previous = f"n{index}"
    lines.append(f"outputs: {{x: {previous}.out}}")
    return "\n".join(lines) + "\n"


def best_of(function, repeats=5, number=2000):
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        function(number)
        best = min(best, (time.perf_counter() - started) / number)
    return best


def main():
    rig = rigraph.loads(rig_text(True))
    frame = [1000]

    def engine(number):
        for _ in range(number):
            frame[0] += 1
            rig.evaluate(frame[0])

    nodes = [rig.graph.node(name) for name in rig.graph.topological_order()]

    def direct(number):
        for step in range(number):
            context = Context(float(step), 24.0)
            value = nodes[0].compute(Inputs(context=context))["out"]
            for node in nodes[1:]:
                value = node.compute(Inputs(a=value, b=1.0, context=context))["out"]

    ours, peer = best_of(engine), best_of(direct)
    cached = rigraph.loads(rig_text(True))
    cached.evaluate(5)

    def cached_frame(number):
        for _ in range(number):
            cached.evaluate(5)

    hit = best_of(cached_frame)
    print(f"engine, {NODES} nodes, every node recomputed at a new frame: {ours * 1e3:.4f} ms a frame "
          f"(goal < 0.2 ms)")
    print(f"  direct calls of the same computes:                    {peer * 1e3:.4f} ms "
          f"(engine / direct = {ours / peer:.2f}x)")
    print(f"  cached frame (nothing recomputed):                    {hit * 1e3:.4f} ms")


if __name__ == "__main__":
    main()
