"""`python -m forage.neural_bench`: `forage-train neural` beside the numpy + scikit-learn
reference (`forage.neural_reference`, the organisers' procedure) on the same synthetic session
and machine, per layer and in all.

The session: `forage-train neural synth` (frames forage renders, spikes from `dense.1` of an
untrained simple-glu-norm). Each model is an untrained `forage-train init` network. forage's
times are its own (`--json`: per layer, and the forward apart). The reference is timed on the
same layer shapes: the real features of the exported ONNX file for the simple family (its node
names are known here), Gaussian features of each layer's width for the others (the readout's
cost depends on the shapes only). The reference's feature extraction is timed apart: the
exported ONNX file's forward over the session's frames in onnxruntime, batches of 128.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from ._binaries import binary
from .neural_reference import kept, layer_r, onnx_features, onnx_forward_seconds

def run(*command: str) -> str:
    return subprocess.run(command, check=True, capture_output=True, text=True).stdout


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m forage.neural_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--bins", type=int, default=20000)
    p.add_argument("--neurons", type=int, default=2000)
    p.add_argument("--models", default="simple-glu-norm,resnet-glu")
    p.add_argument("--no-reference", action="store_true", help="time forage only")
    p.add_argument("--json", action="store_true", help="one JSON object per model")
    args = p.parse_args(argv)
    # k (~1,000) exceeds the width of the 256-wide layers: scikit-learn says so once per fold.
    warnings.filterwarnings("ignore", message="The number of components is higher")
    train = binary("forage-train")
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        session = folder / "session.npz"
        generator = folder / "generator.ckpt"
        run(train, "init", "--model", "simple-glu-norm", "--seed", "0", "--policy-head-gain", "1", "--out", str(generator))
        started = time.perf_counter()
        run(train, "neural", "synth", "--checkpoint", str(generator), "--out", str(session),
            "--bins", str(args.bins), "--neurons", str(args.neurons), "--seed", "0")
        print(f"session: {args.bins} bins, {args.neurons} neurons ({time.perf_counter() - started:.0f} s to synthesise)",
              file=sys.stderr)
        frames, spikes = kept(session)
        for model in args.models.split(","):
            ckpt = generator if model == "simple-glu-norm" else folder / f"{model}.ckpt"
            if not ckpt.exists():
                run(train, "init", "--model", model, "--seed", "0", "--out", str(ckpt))
            started = time.perf_counter()
            report = json.loads(run(train, "neural", "--checkpoint", str(ckpt), "--data", str(session), "--json"))
            forage_wall = time.perf_counter() - started
            (s,) = report["sessions"]
            rows = []
            reference_total = 0.0
            features = {}
            reference_forward = None
            if not args.no_reference:
                agent = folder / f"{model}.onnx"
                run(train, "export", "--checkpoint", str(ckpt), "--out", str(agent))
                reference_forward = onnx_forward_seconds(agent, frames)
                if model.startswith("simple"):
                    features = onnx_features(agent, frames, [l["layer"] for l in s["layers"]])
            for layer in s["layers"]:
                reference = None
                if not args.no_reference:
                    x = features.get(layer["layer"])
                    if x is None:
                        x = np.random.default_rng(0).standard_normal((spikes.shape[0], layer["features"]), dtype=np.float32)
                    t = time.perf_counter()
                    layer_r(x, spikes, project=True)
                    reference = time.perf_counter() - t
                    reference_total += reference
                    del x
                rows.append({"layer": layer["layer"], "features": layer["features"], "forage_s": layer["seconds"],
                             "reference_s": reference, "mean_r": layer["mean_r"]})
            result = {"bench": "neural", "model": model, "bins": spikes.shape[0], "neurons": args.neurons,
                      "forage_s": forage_wall, "forage_forward_s": s["forward_seconds"],
                      "reference_readout_s": reference_total if not args.no_reference else None,
                      "reference_forward_s": reference_forward, "layers": rows}
            if args.json:
                print(json.dumps(result))
            else:
                print(f"{model}: forage {forage_wall:.1f} s in all (forward {s['forward_seconds']:.1f} s)"
                      + (f", reference readout {reference_total:.1f} s (onnxruntime forward {reference_forward:.1f} s apart)"
                         if not args.no_reference else ""))
                print(f"  {'layer':<16} {'features':>9} {'forage s':>9} {'sklearn s':>10} {'mean r':>8}")
                for row in rows:
                    ref = f"{row['reference_s']:.2f}" if row["reference_s"] is not None else "-"
                    print(f"  {row['layer']:<16} {row['features']:>9} {row['forage_s']:>9.2f} {ref:>10} {row['mean_r']:>8.4f}")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
