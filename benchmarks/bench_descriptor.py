"""Milliseconds per 128-D face descriptor: dlib vs the PyTorch port (crowdgen.impression.dlib_torch).

    .venv/bin/python benchmarks/bench_descriptor.py [--threads 2] [--repeats 7]

Chips are real faces from /work/shared/data/omi/images when present (else random
pixels, which time the same); also prints the max abs difference to dlib.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from crowdgen.impression import dlib_models, dlib_torch

OMI_IMAGES = Path("/work/shared/data/omi/images")


def real_chips(n: int) -> np.ndarray | None:
    import dlib
    from PIL import Image

    if not OMI_IMAGES.is_dir():
        return None
    det, sp = dlib_models.detector(), dlib_models.shape_predictor_5()
    chips = []
    for path in sorted(OMI_IMAGES.glob("*.jpg")):
        img = np.asarray(Image.open(path).convert("RGB"))
        rects = list(det(img, 0))
        if rects:
            chips.append(dlib.get_face_chip(img, sp(img, rects[0]), size=150, padding=0.25))
        if len(chips) == n:
            break
    return np.stack(chips) if chips else None


def timing(fn, per_call: int, repeats: int) -> str:
    """'best / median ms per descriptor' over ``repeats`` timed calls after 2 warm-ups."""
    for _ in range(2):
        fn()
    times = []
    for _ in range(repeats):
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(1000.0 * (time.perf_counter() - t) / per_call)
    return f"{min(times):7.1f} best {float(np.median(times)):7.1f} median ms/descriptor"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    t = time.perf_counter()
    dlib_torch._parse_bytes(dlib_models.model_path(dlib_models.RESNET).read_bytes())
    print(f"parse .dat: {1000 * (time.perf_counter() - t):.0f} ms")

    chips = real_chips(16)
    source = "OMI face chips"
    if chips is None:
        chips = np.random.default_rng(0).integers(0, 256, (16, 150, 150, 3), dtype=np.uint8)
        source = "random chips"
    big = np.concatenate([chips] * 4)  # 64
    enc = dlib_models.face_encoder()
    ref = np.array([np.asarray(enc.compute_face_descriptor(c)) for c in chips])
    got = dlib_torch.descriptors(chips)
    print(f"{len(chips)} {source}: max |torch - dlib| = {np.abs(got - ref).max():.2e} "
          f"(descriptor max |x| {np.abs(ref).max():.2f})")

    dev = dlib_torch.device()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {dev}")
    r = args.repeats
    print(f"dlib single    : {timing(lambda: enc.compute_face_descriptor(chips[0]), 1, r)}")
    print(f"torch single   : {timing(lambda: dlib_torch.descriptors(chips[:1]), 1, r)}")
    print(f"torch batch 16 : {timing(lambda: dlib_torch.descriptors(chips, batch_size=16), 16, r)}")
    print(f"torch batch 64 : {timing(lambda: dlib_torch.descriptors(big, batch_size=64), 64, r)}")
    if dev.type == "cuda":
        print(f"  (on {torch.cuda.get_device_name()})")


if __name__ == "__main__":
    main()
