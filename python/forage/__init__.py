"""forage from Python: a Gymnasium vector env over `forage-sim`'s shared memory
(`forage.VectorEnv`), and Track 1 evaluation of any ML-Agents ONNX agent
(`python -m forage.eval agent.onnx`)."""

from .client import ForageError, ProtocolMismatch, SimulatorGone
from .protocol import Protocol
from .vector_env import CONDITION_NAMES, CONDITIONS, VectorEnv

__all__ = [
    "CONDITIONS",
    "CONDITION_NAMES",
    "ForageError",
    "Protocol",
    "ProtocolMismatch",
    "SimulatorGone",
    "VectorEnv",
]
