"""Exceptions raised when a diagram is built or compiled; each names the block(s) at fault."""


class DiagramError(ValueError):
    """An invalid diagram: the message says which block(s) and what to do."""


class CycleError(DiagramError):
    """Input/reward connections form a cycle."""


class ConnectionError_(DiagramError):
    """A connection is invalid (unknown block, reward into a block that cannot learn, ...)."""


class ShapeError(DiagramError):
    """An input's shape or dtype cannot feed the receiving block."""


class SinkError(DiagramError):
    """No block, or more than one block, can produce the environment's action."""
