"""Export CDR from frame and boxes to distances: `torch.export`, and ONNX where the `onnx` and
`onnxscript` packages are installed (checked with `onnxruntime` when present).

    python -m cdr.inference.export --ckpt logs/train/runs/<time> --out cdr.pt2 [--size 1242 375]
        [--boxes 16] [--onnx cdr.onnx]

The program is `cdr.inference.predictor.FrameDistances` followed by σ in metres:
    (frames (B, 3, H, W) uint8 RGB, boxes (N, 4) int64 pixel corners, frame_index (N,) int64,
     fx (N,), fy (N,) float32 focal lengths in pixels) -> (distance (N,) m, sigma (N,) m)
(σ is meaningful for WKLD models only: `with_sigma` in the metadata). Crops have a static
side, so the whole path traces. N is static: pad the boxes to the exported count with any valid
box and drop those outputs. Frames of the training camera's size (within 2 % of 1242×375) take
the training path and the exported program accepts any such size; a program exported for
another camera accepts that frame size only (its resize grid depends on it).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
from pathlib import Path

import torch
from torch import nn
from torch.export import Dim, ExportedProgram

from cdr.data.crops import NOMINAL_SIZE
from cdr.errors import ConfigError
from cdr.inference.predictor import TRAINING_SIZE_TOLERANCE, FrameDistances, Predictor, working_grid
from cdr.method.losses import sigma_metres

METADATA_FILE = "cdr.json"


class OnnxUnavailable(RuntimeError):
    """ONNX export needs packages that are not installed; the message says which."""


class DistancesInMetres(nn.Module):
    """FrameDistances with σ in metres instead of the log-variance α."""

    def __init__(self, frame_model: FrameDistances):
        super().__init__()
        self.frame_model = frame_model

    def forward(self, frames, boxes, frame_index, fx, fy):
        distance, alpha = self.frame_model(frames, boxes, frame_index, fx, fy)
        return distance, sigma_metres(alpha)


def example_inputs(width: int, height: int, n_boxes: int, frames: int = 1,
                   device: str | torch.device = "cpu", seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random frames and n_boxes valid boxes spread over the first frame: inputs to trace and
    check with."""
    generator = torch.Generator().manual_seed(seed)
    side = max(2, min(width, height) // 4)
    x1 = torch.linspace(0, width - side, n_boxes).long()
    y1 = torch.linspace(0, height - side, n_boxes).long().flip(0)
    boxes = torch.stack([x1, y1, x1 + side, y1 + side], 1)
    frame = torch.randint(0, 256, (frames, 3, height, width), dtype=torch.uint8,
                          generator=generator)
    focal = torch.full((n_boxes,), 721.5)
    return tuple(t.to(device) for t in (frame, boxes, torch.zeros(n_boxes, dtype=torch.int64),
                                        focal, focal.clone()))


def _net(model) -> nn.Module:
    """The CDRNet of a Predictor or FrameDistances, or the CDRNet itself."""
    return model.net if isinstance(model, Predictor | FrameDistances) else model


def export_program(model, frames: torch.Tensor, boxes: torch.Tensor,
                   frame_index: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor
                   ) -> ExportedProgram:
    """Trace a Predictor, FrameDistances or CDRNet for frames of the example's size.

    The resize grid follows from the example frame's size (as the predictor chooses it). On
    the training path the program accepts every frame size within the training tolerance."""
    height, width = frames.shape[-2:]
    net = _net(model)
    if net.box_inputs:
        # the program's signature has no class input yet
        raise ConfigError("export: this model takes each box's class (model.box_inputs), "
                          "which the exported program cannot take yet; use predict.py")
    grid = working_grid(width, height, net.crop)
    wrapped = DistancesInMetres(FrameDistances(net, grid)).eval()
    frame_dims = None
    if grid is None:
        nominal_w, nominal_h = NOMINAL_SIZE
        tol = TRAINING_SIZE_TOLERANCE
        frame_dims = {2: Dim("height", min=math.ceil(nominal_h * (1 - tol)),
                             max=math.floor(nominal_h * (1 + tol))),
                      3: Dim("width", min=math.ceil(nominal_w * (1 - tol)),
                             max=math.floor(nominal_w * (1 + tol)))}
    with torch.no_grad():
        return torch.export.export(wrapped, (frames, boxes, frame_index, fx, fy),
                                   dynamic_shapes=(frame_dims, None, None, None, None))


def program_metadata(predictor: Predictor, frames: torch.Tensor, n_boxes: int) -> dict:
    height, width = frames.shape[-2:]
    return {"checkpoint": predictor.source, "with_sigma": predictor.with_sigma,
            "crop": predictor.crop.as_dict(), "crop_side": predictor.crop.side,
            "focal": predictor.net.focal,
            "frame_size": [int(width), int(height)], "frames": int(frames.shape[0]),
            "boxes": int(n_boxes), "working_grid": list(predictor.grid_for(width, height)),
            "training_path": working_grid(width, height, predictor.crop) is None,
            "train_focal": list(predictor.train_focal),
            "outputs": ["distance_m", "sigma_m"]}


def save_program(program: ExportedProgram, path: str | Path, metadata: dict) -> Path:
    """A .pt2 file with the program and its metadata (cdr.json inside)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.export.save(program, path, extra_files={METADATA_FILE: json.dumps(metadata)})
    return path


def load_program(path: str | Path) -> tuple[ExportedProgram, dict]:
    """(program, metadata); call `program.module()(frames, boxes, frame_index, fx, fy)`."""
    extra = {METADATA_FILE: ""}
    program = torch.export.load(Path(path), extra_files=extra)
    return program, json.loads(extra[METADATA_FILE] or "{}")


def onnx_status() -> str | None:
    """None where ONNX export can run, else the reason it cannot."""
    missing = [m for m in ("onnx", "onnxscript") if importlib.util.find_spec(m) is None]
    if missing:
        return (f"ONNX export skipped: {' and '.join(missing)} not installed "
                f"(pip install {' '.join(missing)})")
    return None


def export_onnx(program: ExportedProgram, inputs: tuple, path: str | Path) -> dict:
    """Write the program as ONNX; with onnxruntime installed, run it on `inputs` and report the
    largest distance difference from the program. Raises OnnxUnavailable without onnx."""
    reason = onnx_status()
    if reason:
        raise OnnxUnavailable(reason)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx_program = torch.onnx.export(program, inputs, dynamo=True)
    onnx_program.save(str(path))
    report = {"onnx": str(path), "checked": False}
    if importlib.util.find_spec("onnxruntime") is None:
        report["check"] = "onnxruntime not installed: not run"
        return report
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {i.name: t.cpu().numpy() for i, t in zip(session.get_inputs(), inputs)}
    distance = session.run(None, feeds)[0]
    with torch.no_grad():
        expected = program.module()(*inputs)[0].cpu().numpy()
    report.update(checked=True, max_abs_diff_m=float(abs(distance - expected).max()))
    return report


def main(argv: list[str] | None = None) -> None:
    from cdr.errors import one_line_errors

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ckpt", required=True, help="a .ckpt file or a run folder")
    parser.add_argument("--out", required=True, type=Path, help="the .pt2 file to write")
    parser.add_argument("--size", type=int, nargs=2, default=list(NOMINAL_SIZE),
                        metavar=("WIDTH", "HEIGHT"), help="frame size (default 1242 375)")
    parser.add_argument("--boxes", type=int, default=16, help="boxes per call (static)")
    parser.add_argument("--frames", type=int, default=1, help="frames per call (static)")
    parser.add_argument("--onnx", type=Path, help="also write ONNX here (needs onnx, onnxscript)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if args.boxes < 1 or args.frames < 1 or min(args.size) < 1:
        parser.error("--boxes, --frames and --size must be positive")
    with one_line_errors():
        predictor = Predictor.load(args.ckpt, args.device)
    inputs = example_inputs(*args.size, args.boxes, args.frames, predictor.device)
    program = export_program(predictor, *inputs)
    save_program(program, args.out, program_metadata(predictor, inputs[0], args.boxes))
    print(f"exported program: {args.out}")
    if args.onnx:
        try:
            print(json.dumps(export_onnx(program, inputs, args.onnx)))
        except OnnxUnavailable as err:
            print(err)


if __name__ == "__main__":
    main()
