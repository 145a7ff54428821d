"""Building and checking a block diagram, and its static order (spec §4.1).

A :class:`Diagram` holds blocks and three kinds of connection:

* **input** ``src -> dst``: ``dst`` receives ``src``'s last output (in connection order);
* **reward** ``src -> dst``: the first element of ``src``'s output is ``dst``'s reward (one per
  block, only into blocks that learn);
* **alarm** ``src -> dst``: ``src``'s alarm output wakes ``dst``.

The three placeholders ``"state"``, ``"reward"`` and ``"last_action"`` are always present. The
static order puts the placeholders first, then a topological sort of the input and reward
connections (networkx; ties broken by insertion order, the action-producing sink last). Alarm
connections are *not* ordering edges, so an alarm from a block later in the order is seen one
cycle late — the timing the whole hierarchy relies on (spec §6).
"""
from __future__ import annotations

from typing import Iterable, Optional, Union

import networkx as nx

from hrljax.blocks.base import Block
from hrljax.blocks.placeholders import LAST_ACTION, PLACEHOLDER_KINDS, REWARD, STATE
from hrljax.errors import ConnectionError_, CycleError, DiagramError, SinkError

BlockRef = Union[str, Block]


def _name(ref: BlockRef) -> str:
    if isinstance(ref, Block):
        return ref.name
    if isinstance(ref, str):
        return ref
    raise DiagramError(f"a connection must name a block (a Block or its name), got {ref!r}")


class Diagram:
    """A block diagram under construction.

    Example::

        dg = Diagram()
        dg.add(high, inputs=["state"], reward="acc", alarms=["low"])
        dg.add(reward_accumulator("acc", 0.99), inputs=["reward"], alarms=["low"])
        ...
    """

    STATE, REWARD, LAST_ACTION = STATE, REWARD, LAST_ACTION

    def __init__(self, name: str = "diagram"):
        self.name = name
        self.blocks: dict[str, Block] = {}
        self.inputs: dict[str, list[str]] = {}
        self.rewards: dict[str, list[str]] = {}
        self.alarms: dict[str, list[str]] = {}

    # -- building -------------------------------------------------------------------------
    def add(self, block: Block, inputs: Iterable[BlockRef] = (), reward: Optional[BlockRef] = None,
            alarms: Iterable[BlockRef] = ()) -> str:
        """Add ``block`` with its input, reward and alarm connections; returns its name."""
        if not isinstance(block, Block):
            raise DiagramError(f"Diagram.add expects a Block, got {type(block).__name__}")
        if block.name in PLACEHOLDER_KINDS:
            raise DiagramError(f"block name {block.name!r} is reserved for a placeholder; rename the block")
        if block.name in self.blocks:
            raise DiagramError(f"duplicate block name {block.name!r}: every block needs a unique name")
        self.blocks[block.name] = block
        self.inputs[block.name] = []
        self.rewards[block.name] = []
        self.alarms[block.name] = []
        for src in inputs:
            self.connect_input(src, block)
        if reward is not None:
            self.connect_reward(reward, block)
        for src in alarms:
            self.connect_alarm(src, block)
        return block.name

    def _dst(self, dst: BlockRef) -> str:
        name = _name(dst)
        if name not in self.blocks:
            raise ConnectionError_(f"connection into {name!r}: no block of that name in the diagram; add it first")
        return name

    def connect_input(self, src: BlockRef, dst: BlockRef) -> None:
        self.inputs[self._dst(dst)].append(_name(src))

    def connect_reward(self, src: BlockRef, dst: BlockRef) -> None:
        self.rewards[self._dst(dst)].append(_name(src))

    def connect_alarm(self, src: BlockRef, dst: BlockRef) -> None:
        self.alarms[self._dst(dst)].append(_name(src))

    # -- queries --------------------------------------------------------------------------
    def all_blocks(self) -> dict[str, Block]:
        """Top-level blocks and the blocks inside selectors, by name."""
        out = dict(self.blocks)
        for block in self.blocks.values():
            for inner in _inner_blocks(block):
                out[inner.name] = inner
        return out

    def reward_source(self, name: str) -> Optional[str]:
        srcs = self.rewards.get(name, [])
        return srcs[0] if srcs else None

    def check(self) -> None:
        """Raise a :class:`DiagramError` naming the block(s) if the diagram is invalid."""
        known = set(PLACEHOLDER_KINDS) | set(self.all_blocks())
        for dst in self.blocks:
            for kind, srcs in (("input", self.inputs[dst]), ("reward", self.rewards[dst]),
                               ("alarm", self.alarms[dst])):
                for src in srcs:
                    if src not in known:
                        raise ConnectionError_(
                            f"{kind} connection {src!r} -> {dst!r}: {src!r} is not in the diagram; add it "
                            f"with Diagram.add (or fix the name)")
                    if src == dst and kind != "alarm":
                        raise CycleError(f"{kind} connection of block {dst!r} to itself; a block cannot feed itself")
            rewards = self.rewards[dst]
            if len(rewards) > 1:
                raise ConnectionError_(f"block {dst!r} has {len(rewards)} reward connections ({', '.join(rewards)}); "
                                       f"a block takes at most one — sum them in a function block first")
            if rewards and not self.blocks[dst].learns:
                raise ConnectionError_(f"reward connection {rewards[0]!r} -> {dst!r}: {dst!r} is a "
                                       f"{self.blocks[dst].kind} block and cannot learn; connect the reward to a "
                                       f"control block")
            if self.blocks[dst].learns and not rewards:
                raise ConnectionError_(f"control block {dst!r} has no reward connection; connect one with "
                                       f"reward=... (e.g. the 'reward' placeholder)")
        if not self.blocks:
            raise SinkError("the diagram has no blocks: add at least a control block producing the action")
        self._graph()  # raises CycleError

    def _graph(self) -> nx.DiGraph:
        g = nx.DiGraph()
        g.add_nodes_from(self.blocks)
        for dst, block in self.blocks.items():
            sources = list(self.inputs[dst]) + list(self.rewards[dst])
            for inner in _inner_blocks(block):
                sources += self.inputs.get(inner.name, []) + self.rewards.get(inner.name, [])
            for src in sources:
                if src in self.blocks and src != dst:
                    g.add_edge(src, dst)
        if not nx.is_directed_acyclic_graph(g):
            cycle = nx.find_cycle(g)
            names = [u for u, _ in cycle]
            raise CycleError("input/reward connections form a cycle through blocks " + " -> ".join(names + names[:1])
                             + "; break it with an alarm connection or remove a connection")
        return g

    def sink(self) -> str:
        """The unique block whose output no block reads: it produces the environment's action.

        Alarm connections do not count as reading an output; event generators (which only
        raise alarms) never produce the action.
        """
        g = self._graph()
        sinks = [n for n in self.blocks if g.out_degree(n) == 0 and self.blocks[n].kind != "event"]
        if len(sinks) != 1:
            raise SinkError(f"the diagram must have exactly one sink block (its output is the env action); found "
                            f"{len(sinks)}: {', '.join(sinks) if sinks else 'none'} — connect the others' outputs "
                            f"or remove them")
        return sinks[0]

    def order(self) -> list[str]:
        """Placeholders, then a topological order of the blocks, the action-producing sink last."""
        self.check()
        sink = self.sink()
        index = {n: i for i, n in enumerate(self.blocks)}
        g = self._graph()
        topo = list(nx.lexicographical_topological_sort(g, key=lambda n: (n == sink, index[n])))
        return list(PLACEHOLDER_KINDS) + topo

    def __repr__(self) -> str:
        return f"Diagram({self.name!r}, blocks={list(self.blocks)})"


def _inner_blocks(block: Block) -> list[Block]:
    out = []
    for item in block.inner:
        out.append(item)
        out.extend(_inner_blocks(item))
    return out
