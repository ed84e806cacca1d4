"""An ML-Agents ONNX agent (forage's export or one trained on the competition's Unity build),
run with onnxruntime as the build runs it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort


class OnnxAgent:
    """Actions from an ML-Agents 2.0 ONNX file.

    `deterministic=True` takes `deterministic_continuous_actions` (the mean), otherwise
    `continuous_actions` (sampled inside the graph, as the build acts). Frames are uint8
    `[n, 1, h, w]`; the agent sees them as `obs_0 = pixel / 255`, NCHW, or NHWC when the file
    asks for `[batch, h, w, 1]`.
    """

    def __init__(self, path: str | Path, deterministic: bool = False, threads: int = 0) -> None:
        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise ValueError(f"{path}: not an ONNX model onnxruntime can load ({e})") from None
        inputs = {i.name: i for i in self.session.get_inputs()}
        if "obs_0" not in inputs:
            raise ValueError(f"{path}: no input obs_0 (inputs: {sorted(inputs)}): not an ML-Agents visual agent")
        shape = inputs["obs_0"].shape
        self.nhwc = len(shape) == 4 and shape[-1] == 1 and shape[1] != 1
        outputs = [o.name for o in self.session.get_outputs()]
        self.output = "deterministic_continuous_actions" if deterministic else "continuous_actions"
        if self.output not in outputs:
            raise ValueError(f"{path}: no output {self.output} (outputs: {outputs})")

    def act(self, frames: np.ndarray) -> np.ndarray:
        """float32 `[n, 3]` actions for uint8 frames `[n, 1, h, w]`."""
        obs = frames.astype(np.float32) * np.float32(1.0 / 255.0)
        if self.nhwc:
            obs = obs.transpose(0, 2, 3, 1)
        (actions,) = self.session.run([self.output], {"obs_0": obs})
        return np.ascontiguousarray(actions, dtype=np.float32)
