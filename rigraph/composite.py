"""Composite stack entries: one rig-file entry that expands into several plain nodes.

The resculptor is one: its entry names a curve, a list of resculpt methods and bind/apply
params, and expands into wrap, method, bind and apply nodes that ``rigraph graph`` shows and that
could also be wired by hand. A composite declares its connectable ``inputs`` and its ``params``
(each an :class:`~rigraph.plugs.In`, usually the very declaration of the inner plug it feeds) and
implements :meth:`Composite.expand`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .plugs import In


@dataclass
class InnerNode:
    """A plain node to add to the graph.

    - ``params``: plug -> ``(value, spec_path)``; ``inputs``: plug -> ``(source "node.plug",
      spec_path)``. The spec paths point into the rig file so problems get the right line.
    """

    name: str
    type: str
    params: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    path: tuple = ()


@dataclass
class Links:
    """Where a composite entry sits in its stack.

    - ``mesh``: the entry's input mesh (the output of the entry above, or the stack's mesh).
    - ``source``: the stack's source mesh (the bind state by default).
    - ``kinematic``: the output of the last entry above that is not a composite, or ``source``.
    """

    mesh: str
    source: str
    kinematic: str


@dataclass
class Expansion:
    """What a composite entry became.

    - ``nodes``: the inner nodes, in an order where sources come before their targets.
    - ``out``: the plug that is the entry's result (the next entry's input mesh).
    - ``params``: entry param -> list of ``(inner node, plug)`` it sets, so ``Rig.set`` of
      ``entry.param`` reaches them.
    - ``views``: named plugs a viewer may show (``reference_curve``, ``weights``...).
    - ``aliases``: an inner plug a user sets by name (``entry/method.plug``) -> every graph plug
      that must follow it (an inner node and its copies), so ``Rig.set`` reaches them all and
      ``Rig.save`` writes one value, where the file gives the named plug's node.
    """

    nodes: list
    out: str
    params: dict = field(default_factory=dict)
    views: dict = field(default_factory=dict)
    aliases: dict = field(default_factory=dict)


class Composite:
    """Base of composite entry types (register with ``rigraph.registry.register_composite``).

    - ``doc``: what the entry does, for ``rigraph nodes``.
    - ``inputs``: connectable plugs of the entry (``curve``...), name -> ``In``.
    - ``params``: value plugs of the entry, name -> ``In``.
    - ``extra_keys``: further keys the entry accepts besides type/inputs/params (``methods``).
    - ``method_params``: params every item of its ``methods`` list takes besides its node type's
      own (the resculptor's ``relative``), name -> ``In``, for the rig-file schema.
    """

    type_name = ""
    doc = ""
    inputs: dict[str, In] = {}
    params: dict[str, In] = {}
    extra_keys: tuple[str, ...] = ()
    method_params: dict[str, In] = {}

    def expand(self, name: str, entry: dict, path: tuple, links: Links) -> Expansion:
        """Turn the entry (the rig file's mapping, already shape-checked) into plain nodes.

        Raise ``ValueError`` for a problem of the entry as a whole; problems of single params or
        connections are found when the inner nodes are built, at the paths given.
        """
        raise NotImplementedError
