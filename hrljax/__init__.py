"""hrljax: hierarchical reinforcement learning as block diagrams, compiled to one JAX program."""
from hrljax import _xla_flags  # noqa: F401  (first: XLA flags only take effect before the backend starts)
from hrljax.compile import CompiledDiagram, compile_diagram
from hrljax.diagram import Diagram
from hrljax.drawing import draw_diagram
from hrljax.parameters import learned_params, with_learned
from hrljax.engine import Plan, Recording, RunMetrics, Runner, ScheduleRunner, experiment_keys
from hrljax.protocol import Results, run_protocol
from hrljax.rollout import Rollout, rollout

__version__ = "0.1.0"
__all__ = ["CompiledDiagram", "Diagram", "Plan", "Recording", "Results", "Rollout", "RunMetrics", "Runner", "ScheduleRunner",
           "compile_diagram", "draw_diagram", "experiment_keys", "learned_params", "rollout", "run_protocol", "with_learned"]

