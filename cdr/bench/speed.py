"""Response speed of CDR against Monodepth2 (the paper's §3.3; docs/method.md §21: "about 10× faster"), end to end
and network alone, in one process.

    python -m cdr.bench.speed [--backbone convnext_small] [--input-size PX] [--threads 1]
                              [--json PATH] [--device cpu|cuda] [--quick]

- CDR end to end: a 1242×375 uint8 frame and N boxes in, distances out on the host: resize to
  621×187, crops, the backbone (`--backbone`: any preset of conf/backbone, default the paper's
  ConvNeXt-Small; `--input-size`: crops resized to it first, as `backbone.input_size`;
  `--taps`: an EfficientNet-Lite's feature taps), regression block, heads, decoder
  (`cdr.inference.predictor.FrameDistances`, the predictor's path).
- Monodepth2 end to end: the same frame resized to 1024×320 (the same antialiased bicubic
  filter; the authors used PIL's LANCZOS), ResNet-18 encoder and depth decoder, the sigmoid
  disparity turned into s and upsampled bilinearly to the frame, D = 5.4 / s (Eq. (1)), then
  the per-box averaging of the data preparation (`cdr.data.lidar.box_distance`) on the host.
- Both networks alone: CDR's on ready crops, Monodepth2's on a ready 1024×320 float image.
- Objects/s of CDR with several frames per call (8 boxes each).

Random weights on both sides (speed does not depend on their values), eval mode. Every figure
is the median over repeats after warm-up; CDR and Monodepth2, under every setting, are timed
in turn in one loop, so a change of machine load hits them all alike. The thread count is fixed (`--threads`, default 1:
on a shared machine more threads than free cores make small workloads erratic). Settings:
the base (fp32, channels_last, `torch.inference_mode`, eager) and one change each:
contiguous memory format, `torch.no_grad`, `torch.compile` (inductor; on the CPU with weight
freezing, its inference setting), and bf16 autocast, eager and compiled, on a GPU and on a
CPU with native bf16 (AVX512-BF16 / AMX).
The ratio is CDR frames/s ÷ Monodepth2 frames/s, keyed by N (`ratio`); `ratio_cpu_time`
is the same by CPU time of this process, which other jobs on a shared machine disturb less.
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from cdr.bench.monodepth2 import INPUT_SIZE
from cdr.data.baseline import STEREO_SCALE, sigmoid_to_scaled_disparity
from cdr.data.crops import NOMINAL_SIZE, resize_frames
from cdr.data.lidar import box_distance
from cdr.inference.predictor import FrameDistances

BOX_COUNTS = (1, 4, 8, 16)
FRAMES_PER_CALL = (1, 4, 8)
BOXES_PER_FRAME = 8
FOCAL_PX = 721.5


@dataclass(frozen=True)
class Setting:
    precision: str = "fp32"  # or "bf16" (autocast)
    channels_last: bool = True
    grad_mode: str = "inference_mode"  # or "no_grad"
    compile: bool = False

    @property
    def name(self) -> str:
        parts = [self.precision, "channels_last" if self.channels_last else "contiguous",
                 self.grad_mode]
        return " ".join(parts + (["compile"] if self.compile else []))


BASE = Setting()


def settings_for(device: torch.device, compile_ok: bool) -> list[Setting]:
    """The base and one change each; bf16 where the device computes in it natively."""
    out = [BASE, replace(BASE, channels_last=False), replace(BASE, grad_mode="no_grad")]
    if compile_ok:
        out.append(replace(BASE, compile=True))
    if device.type == "cuda" or (device.type == "cpu"
                                 and torch.ops.mkldnn._is_mkldnn_bf16_supported()):
        out.append(replace(BASE, precision="bf16"))
        if compile_ok:
            out.append(replace(BASE, precision="bf16", compile=True))
    return out


def random_boxes(n: int, width: int, height: int, seed: int) -> torch.Tensor:
    """n integer boxes of 20-150 px inside a width×height frame."""
    g = torch.Generator().manual_seed(seed)
    size = torch.randint(20, 150, (n, 2), generator=g)
    size = torch.minimum(size, torch.tensor([width - 1, height - 1]))
    x1 = (torch.rand(n, generator=g) * (width - size[:, 0])).long()
    y1 = (torch.rand(n, generator=g) * (height - size[:, 1])).long()
    return torch.stack([x1, y1, x1 + size[:, 0], y1 + size[:, 1]], 1)


class CDREndToEnd:
    """Frames and boxes in, distances (numpy, on the host) out."""

    def __init__(self, net, compiled: bool):
        model = FrameDistances(net).eval()
        self.model = torch.compile(model) if compiled else model

    def __call__(self, frames, boxes, frame_index, fx, fy) -> np.ndarray:
        return self.model(frames, boxes, frame_index, fx, fy)[0].float().cpu().numpy()


class Monodepth2EndToEnd:
    """Frames and boxes in, per-box distances from the dense depth (numpy) out."""

    def __init__(self, model, channels_last: bool, compiled: bool,
                 input_size: tuple[int, int] = INPUT_SIZE):
        self.network = model
        self.input_size = input_size
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.dense = torch.compile(self.dense_depth) if compiled else self.dense_depth

    def dense_depth(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) uint8 -> (B, H, W) metric depth: resize, network, σ -> s, bilinear
        upsampling of s to the frame, D = 5.4 / s."""
        height, width = frames.shape[-2:]
        x = resize_frames(frames, self.input_size).float() / 255
        sigma = self.network(x.contiguous(memory_format=self.memory_format))
        s = F.interpolate(sigmoid_to_scaled_disparity(sigma.float()), size=(height, width),
                          mode="bilinear", align_corners=False)
        return STEREO_SCALE / s[:, 0]

    def __call__(self, frames, boxes, frame_index, fx, fy) -> np.ndarray:
        depth = self.dense(frames).cpu().numpy()
        return np.array([box_distance(depth[i], *b).distance
                         for i, b in zip(frame_index.tolist(), boxes.tolist())])


class Timing(NamedTuple):
    """Median seconds of one call: wall clock, and CPU time of this process (on a shared
    machine the wall time grows with the other jobs' load, the CPU time much less)."""
    wall: float
    cpu: float


def alternate(functions: dict, repeats: int, warmup: int,
              sync: Callable[[], None]) -> dict[object, Timing]:
    """Median timings of each function, called in turn in one loop after `warmup` rounds."""
    wall: dict = {name: [] for name in functions}
    cpu: dict = {name: [] for name in functions}
    for i in range(warmup + repeats):
        for name, fn in functions.items():
            sync()
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            sync()
            if i >= warmup:
                wall[name].append(time.perf_counter() - start)
                cpu[name].append(time.process_time() - start_cpu)
    return {name: Timing(statistics.median(wall[name]), statistics.median(cpu[name]))
            for name in functions}


def figures(cdr: Timing, monodepth2: Timing) -> dict:
    """Frames/s of both and the ratio CDR / Monodepth2 (by wall clock, and by CPU time)."""
    return {"cdr_fps": 1 / cdr.wall, "monodepth2_fps": 1 / monodepth2.wall,
            "ratio": monodepth2.wall / cdr.wall, "ratio_cpu_time": monodepth2.cpu / cdr.cpu}


class Variant:
    """One setting's four timed callables (CDR and Monodepth2, end to end and network alone),
    each run inside the setting's grad mode and autocast."""

    def __init__(self, setting: Setting, net, md2, device: torch.device,
                 md2_size: tuple[int, int]):
        self.setting = setting
        self.device = device
        self.cdr = CDREndToEnd(net, setting.compile)
        self.monodepth2 = Monodepth2EndToEnd(md2, setting.channels_last, setting.compile,
                                             md2_size)
        self.cdr_net = torch.compile(net) if setting.compile else net
        self.monodepth2_net = torch.compile(md2) if setting.compile else md2
        self.memory_format = torch.channels_last if setting.channels_last else \
            torch.contiguous_format

    def call(self, fn: Callable, *args, **kwargs):
        grad = (torch.inference_mode() if self.setting.grad_mode == "inference_mode"
                else torch.no_grad())
        autocast = (torch.autocast(self.device.type, dtype=torch.bfloat16)
                    if self.setting.precision == "bf16" else nullcontext())
        with grad, autocast:
            return fn(*args, **kwargs)


def models_by_format(net, md2, settings: list[Setting]) -> dict[bool, tuple]:
    """(CDRNet, Monodepth2) per memory format the settings use (channels_last: True/False):
    copies, so that every setting can be timed in the same loop."""
    out = {}
    for channels_last in sorted({s.channels_last for s in settings}):
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        net_copy, md2_copy = copy.deepcopy(net), copy.deepcopy(md2)
        net_copy.channels_last = channels_last
        out[channels_last] = (net_copy.to(memory_format=fmt), md2_copy.to(memory_format=fmt))
    return out


def measure(net, md2, settings: list[Setting], device: torch.device, box_counts,
            frames_per_call, repeats: int, warmup: int, frame_size=NOMINAL_SIZE,
            md2_size=INPUT_SIZE) -> list[dict]:
    """Every figure of every setting; all settings alternate in one loop per figure, so a change
    of machine load hits them all alike."""
    width, height = frame_size
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    if any(s.compile for s in settings):
        # the compiled settings share one forward per network, recompiled for each precision,
        # box count and frame count: past dynamo's default limit of 8 it would fall back to
        # eager and time that instead
        torch._dynamo.config.recompile_limit = 64
        if device.type == "cpu":
            import torch._inductor.config as inductor_config

            inductor_config.freezing = True
    models = models_by_format(net, md2, settings)
    variants = [Variant(s, *models[s.channels_last], device, md2_size) for s in settings]
    frame = torch.randint(0, 256, (1, 3, height, width), dtype=torch.uint8).to(device)
    image = torch.rand(1, 3, md2_size[1], md2_size[0], device=device)
    results = [{"setting": asdict(s), "name": s.name, "end_to_end": {}, "networks": {},
                "objects_per_s": {}} for s in settings]
    for n in box_counts:
        boxes = random_boxes(n, width, height, seed=n).to(device)
        index = torch.zeros(n, dtype=torch.int64, device=device)
        focal = torch.full((n,), FOCAL_PX, device=device)
        args = (frame, boxes, index, focal, focal)
        with torch.inference_mode():
            crops = net.preprocess(frame, boxes, index)
        size = torch.tensor([[width, height]], device=device).expand(n, 2)
        functions = {}
        for k, v in enumerate(variants):
            x = image.contiguous(memory_format=v.memory_format)
            functions[(k, "cdr")] = partial(v.call, v.cdr, *args)
            functions[(k, "monodepth2")] = partial(v.call, v.monodepth2, *args)
            functions[(k, "cdr_net")] = partial(v.call, v.cdr_net, boxes.float(), size, focal,
                                                focal, crops=crops)
            functions[(k, "monodepth2_net")] = partial(v.call, v.monodepth2_net, x)
        t = alternate(functions, repeats, warmup, sync)
        for k, (v, r) in enumerate(zip(variants, results)):
            e2e = r["end_to_end"][n] = figures(t[(k, "cdr")], t[(k, "monodepth2")])
            alone = r["networks"][n] = figures(t[(k, "cdr_net")], t[(k, "monodepth2_net")])
            print(f"{v.setting.name:<42} N={n:<3} end to end: CDR {e2e['cdr_fps']:6.2f} fps, "
                  f"Monodepth2 {e2e['monodepth2_fps']:5.2f} fps, ratio {e2e['ratio']:5.2f} "
                  f"(CPU time {e2e['ratio_cpu_time']:5.2f}) | networks: CDR "
                  f"{alone['cdr_fps']:6.2f}, Monodepth2 {alone['monodepth2_fps']:5.2f}, ratio "
                  f"{alone['ratio']:5.2f}", flush=True)
    for b in frames_per_call:
        frames = torch.randint(0, 256, (b, 3, height, width), dtype=torch.uint8).to(device)
        n = b * BOXES_PER_FRAME
        args = (frames, random_boxes(n, width, height, seed=100 + b).to(device),
                torch.arange(b, device=device).repeat_interleave(BOXES_PER_FRAME),
                torch.full((n,), FOCAL_PX, device=device), torch.full((n,), FOCAL_PX,
                                                                      device=device))
        t = alternate({k: partial(v.call, v.cdr, *args) for k, v in enumerate(variants)},
                      repeats, warmup, sync)
        for k, (v, r) in enumerate(zip(variants, results)):
            r["objects_per_s"][b] = n / t[k].wall
            print(f"{v.setting.name:<42} {b} frames x {BOXES_PER_FRAME} boxes per call: CDR "
                  f"{n / t[k].wall:7.1f} objects/s", flush=True)
    return results


def compile_works(device: torch.device) -> str | None:
    """None where torch.compile runs here, else why not (one line)."""
    try:
        torch.compile(lambda x: x * 2 + 1)(torch.ones(4, device=device))
    except Exception as err:  # inductor raises many types when no compiler or backend is usable
        return f"{type(err).__name__}: {' '.join(str(err).split())[:200]}"
    return None


def effects(results: list[dict]) -> dict:
    """What each changed option does to the base's end-to-end frames/s (×, per N)."""
    base = next(r for r in results if r["name"] == BASE.name)
    out = {}
    for r in results:
        if r is base:
            continue
        out[r["name"]] = {n: {side: r["end_to_end"][n][f"{side}_fps"]
                              / base["end_to_end"][n][f"{side}_fps"]
                              for side in ("cdr", "monodepth2")} for n in r["end_to_end"]}
    return out


def main(argv: list[str] | None = None) -> None:
    from cdr.bench.monodepth2 import Monodepth2
    from cdr.models.backbone import build_backbone
    from cdr.models.cdr import CDRNet

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backbone", default="convnext_small",
                        help="a backbone preset (convnext_tiny|small|base, efficientnet_lite0|1|2)")
    parser.add_argument("--input-size", type=int, default=None,
                        help="crops resized to this side before the backbone (default: the "
                             "crop side)")
    parser.add_argument("--taps", nargs="+", default=None,
                        help="EfficientNet-Lite feature taps (default: stage5 stage6 head)")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads (fixed)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--boxes", type=int, nargs="+", default=list(BOX_COUNTS))
    parser.add_argument("--frames", type=int, nargs="+", default=list(FRAMES_PER_CALL),
                        help="frames per call for objects/s")
    parser.add_argument("--no-compile", action="store_true", help="leave torch.compile out")
    parser.add_argument("--quick", action="store_true",
                        help="the base setting only, 3 repeats: a smoke run")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    where = (torch.cuda.get_device_name(device) if device.type == "cuda"
             else platform.processor() or platform.machine())
    backbone = build_backbone(args.backbone, input_size=args.input_size, taps=args.taps)
    net = CDRNet(backbone).eval().to(device)
    input_side = backbone.input_size or net.crop.side
    md2 = Monodepth2().eval().to(device)
    compile_problem = "left out (--no-compile)" if args.no_compile else compile_works(device)
    settings = [BASE] if args.quick else settings_for(device, compile_problem is None)
    repeats, warmup = (3, 1) if args.quick else (args.repeats, args.warmup)
    print(f"CDR ({args.backbone}, {net.crop.side}px crops at {input_side}px, {backbone.out_dim}-d "
          f"features) vs Monodepth2 (ResNet-18, "
          f"{INPUT_SIZE[0]}x{INPUT_SIZE[1]}) on a {NOMINAL_SIZE[0]}x{NOMINAL_SIZE[1]} frame; "
          f"{device} ({where}), {args.threads} threads, torch {torch.__version__}; median of "
          f"{repeats} after {warmup} warm-up" + (f"; compile: {compile_problem}"
                                                 if compile_problem else ""), flush=True)
    results = measure(net, md2, settings, device, args.boxes, args.frames, repeats, warmup)
    base = results[0]
    report = {"device": str(device), "device_name": where, "threads": args.threads,
              "torch": torch.__version__, "repeats": repeats, "warmup": warmup,
              "frame_size": list(NOMINAL_SIZE), "monodepth2_input": list(INPUT_SIZE),
              "crop_side": net.crop.side, "backbone": args.backbone, "input_size": input_side,
              "taps": None if backbone.taps is None else list(backbone.taps),
              "features": backbone.out_dim, "compile": compile_problem or "ok",
              "base": BASE.name, "ratio": {n: v["ratio"] for n, v in base["end_to_end"].items()},
              "ratio_cpu_time": {n: v["ratio_cpu_time"] for n, v in base["end_to_end"].items()},
              "effects": effects(results), "results": results}
    print(f"ratio CDR ({args.backbone} at {input_side}px) / Monodepth2 end to end ("
          + BASE.name + "): " + ", ".join(
        f"N={n}: {r:.2f}" for n, r in report["ratio"].items()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
