"""PyTorch port of dlib's ResNet face descriptor, reading dlib's own ``.dat`` file.

``dlib_face_recognition_resnet_model_v1.dat`` is parsed here with numpy (no dlib
call, no pickle): the weights are the very floats dlib loads, and the forward pass
reproduces dlib's arithmetic, so descriptors agree with
``face_recognition_model_v1.compute_face_descriptor`` to float32 rounding while
running batched, on a GPU when there is one.

Format, as written by dlib's ``serialize()`` (see ``docs/descriptor.md``):

* integers: a control byte (low nibble = byte count, 0x80 = negative) then that many
  little-endian magnitude bytes; strings: such an integer length then the bytes;
  ``bool``: one ASCII byte ``'1'``/``'0'``;
* scalar floats/doubles: two integers, mantissa and exponent, value
  ``ldexp(mantissa, exponent)`` (exponents 32000/32001/32002 mean inf/-inf/nan);
* tensors (``resizable_tensor`` version 2): version, n, k, nr, nc, then n*k*nr*nc raw
  little-endian float32; ``alias_tensor``: version 1 and the four sizes only;
* networks: ``add_loss_layer`` writes version, the loss details, then its subnet;
  ``add_layer`` writes version 2, its subnet *first*, then the layer details and a
  trailer (3 bools, 3 tensors); tag/skip layers write version 1 and their subnet;
  the add_layer right on the input writes version 3, the input layer, its details
  and a longer trailer.  So the file is a run of version numbers from the loss down
  to the input, then the layer details from the input up.
"""
from __future__ import annotations

import contextlib
import functools
import math
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from crowdgen.errors import AssetError
from crowdgen.impression import dlib_models

__all__ = ["load_dlib_resnet", "descriptors", "parse_dat", "DlibResNet", "device", "full_fp32"]

CHIP_SIZE = 150


def device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@contextlib.contextmanager
def full_fp32(dev: torch.device):
    """Run CUDA convolutions and matmuls in IEEE float32 (no TF32), as dlib does.

    cuDNN convolutions default to TF32 on Ampere and later, whose 10-bit mantissa
    would cost the 1e-3 agreement with dlib; the previous settings are restored.
    """
    if dev.type != "cuda":
        yield
        return
    conv, mm = getattr(torch.backends.cudnn, "conv", None), torch.backends.cuda.matmul
    if conv is not None and hasattr(conv, "fp32_precision"):   # torch >= 2.9 API
        targets = [(conv, "fp32_precision", "ieee"), (mm, "fp32_precision", "ieee")]
    else:
        targets = [(torch.backends.cudnn, "allow_tf32", False), (mm, "allow_tf32", False)]
    saved = [(obj, name, getattr(obj, name)) for obj, name, _ in targets]
    try:
        for obj, name, value in targets:
            setattr(obj, name, value)
        yield
    finally:
        for obj, name, value in reversed(saved):
            setattr(obj, name, value)


# ---------------------------------------------------------------------------------
# dlib serialization primitives


class _Reader:
    def __init__(self, buf: bytes):
        self.buf = memoryview(buf)
        self.pos = 0

    def _take(self, n: int) -> memoryview:
        if self.pos + n > len(self.buf):
            raise AssetError("dlib .dat file ends early", where=f"byte {self.pos}")
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def int(self) -> int:
        ctrl = self._take(1)[0]
        size = ctrl & 0x0F
        if size == 0 or size > 8:
            raise AssetError("bad integer control byte in dlib .dat file",
                             where=f"byte {self.pos - 1}: 0x{ctrl:02x}")
        val = int.from_bytes(self._take(size), "little")
        return -val if ctrl & 0x80 else val

    def str(self) -> str:
        return bytes(self._take(self.int())).decode("latin-1")

    def bool(self) -> bool:
        ch = bytes(self._take(1))
        if ch not in (b"0", b"1"):
            raise AssetError("bad bool in dlib .dat file", where=f"byte {self.pos - 1}")
        return ch == b"1"

    def float(self) -> float:
        if self.buf[self.pos] & 0x70:
            raise AssetError("old ASCII float format in dlib .dat file is not supported",
                             where=f"byte {self.pos}")
        mantissa, exponent = self.int(), self.int()
        special = {32000: math.inf, 32001: -math.inf, 32002: math.nan}
        if exponent >= 32000:
            return special[exponent]
        return math.ldexp(float(mantissa), exponent)

    def tensor(self) -> np.ndarray:
        version = self.int()
        if version != 2:
            raise AssetError(f"unsupported dlib tensor version {version}",
                             where=f"byte {self.pos}")
        shape = tuple(self.int() for _ in range(4))  # n, k, nr, nc
        count = int(np.prod(shape))
        data = np.frombuffer(self._take(4 * count), dtype="<f4").astype(np.float32)
        return data.reshape(shape)

    def alias(self) -> tuple[int, int, int, int]:
        version = self.int()
        if version != 1:
            raise AssetError(f"unsupported dlib alias_tensor version {version}",
                             where=f"byte {self.pos}")
        return tuple(self.int() for _ in range(4))


@dataclass
class Layer:
    """One layer's details as stored in the file (``kind`` is dlib's version string)."""

    kind: str
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    ints: dict[str, int] = field(default_factory=dict)


def _read_details(r: _Reader) -> Layer:
    kind = r.str()
    lay = Layer(kind)
    if kind == "con_4":
        params = r.tensor().reshape(-1)
        for key in ("num_filters", "nr", "nc", "stride_y", "stride_x", "pad_y", "pad_x"):
            lay.ints[key] = r.int()
        filt, bias = r.alias(), r.alias()
        for _ in range(4):  # learning-rate / weight-decay multipliers
            r.float()
        nf = int(np.prod(filt))
        lay.arrays["weight"] = params[:nf].reshape(filt)            # (out, in, kh, kw)
        lay.arrays["bias"] = params[nf:nf + int(np.prod(bias))].reshape(-1)
    elif kind == "affine_":
        params = r.tensor().reshape(-1)
        gamma, beta = r.alias(), r.alias()
        lay.ints["mode"] = r.int()  # 0 = CONV_MODE (per channel), 1 = FC_MODE
        ng = int(np.prod(gamma))
        lay.arrays["gamma"] = params[:ng]
        lay.arrays["beta"] = params[ng:ng + int(np.prod(beta))]
    elif kind in ("relu_", "add_prev_"):
        pass
    elif kind in ("max_pool_2", "avg_pool_2"):
        for key in ("nr", "nc", "stride_y", "stride_x", "pad_y", "pad_x"):
            lay.ints[key] = r.int()
    elif kind in ("fc_2", "fc_3"):
        lay.ints["num_outputs"], lay.ints["num_inputs"] = r.int(), r.int()
        params = r.tensor().reshape(-1)
        w, b = r.alias(), r.alias()
        lay.ints["bias_mode"] = r.int()  # 0 = FC_HAS_BIAS, 1 = FC_NO_BIAS
        for _ in range(4):
            r.float()
        if kind == "fc_3":
            lay.ints["use_bias"] = int(r.bool())
        nw = int(np.prod(w))
        lay.arrays["weight"] = params[:nw].reshape(lay.ints["num_inputs"], lay.ints["num_outputs"])
        nb = int(np.prod(b))
        if nb:
            lay.arrays["bias"] = params[nw:nw + nb].reshape(-1)
    else:
        raise AssetError(f"unsupported dlib layer {kind!r} in .dat file", where=f"byte {r.pos}")
    return lay


def _skip_trailer(r: _Reader, input_level: bool) -> None:
    for _ in range(3):   # setup_called, gradient_input_is_stale, output/gradient disabled
        r.bool()
    for _ in range(3):   # x_grad, cached_output, params_grad (grad_final at the input)
        r.tensor()
    if input_level:
        r.int()          # _sample_expansion_factor


@dataclass
class ParsedNet:
    mean_rgb: tuple[float, float, float]
    size: int
    layers: list[Layer]      # computational layers, input side first
    pattern: str             # 'L' per add_layer, 'T' per tag/skip layer, input side first
    loss: str


def _parse_bytes(buf: bytes) -> ParsedNet:
    r = _Reader(buf)
    if r.int() != 1:
        raise AssetError("unexpected add_loss_layer version in dlib .dat file")
    loss = r.str()
    if loss != "loss_metric_2":
        raise AssetError(f"expected loss_metric_2, found {loss!r}")
    r.float(), r.float()  # margin, distance threshold
    chain = []
    while True:
        v = r.int()
        if v == 3:      # the add_layer that sits on the input layer
            break
        if v not in (1, 2):
            raise AssetError(f"unexpected layer version {v} in dlib .dat file", where=f"byte {r.pos}")
        chain.append("L" if v == 2 else "T")
    if r.str() != "input_rgb_image_sized":
        raise AssetError("expected input_rgb_image_sized in dlib .dat file")
    mean = (r.float(), r.float(), r.float())
    nr, nc = r.int(), r.int()
    layers = [_read_details(r)]
    _skip_trailer(r, input_level=True)
    for item in reversed(chain):
        if item == "L":
            layers.append(_read_details(r))
            _skip_trailer(r, input_level=False)
    if r.pos != len(buf):
        raise AssetError(f"{len(buf) - r.pos} unparsed bytes at end of dlib .dat file")
    if nr != nc:
        raise AssetError("non-square input size in dlib .dat file")
    pattern = "L" + "".join(reversed(chain))
    return ParsedNet(mean, nr, layers, pattern, loss)


def _default_path() -> Path:
    return dlib_models.model_path(dlib_models.RESNET)


@functools.lru_cache(maxsize=4)
def _parse_cached(path: str, mtime_ns: int, size: int) -> ParsedNet:
    return _parse_bytes(Path(path).read_bytes())


def parse_dat(path: str | os.PathLike | None = None) -> ParsedNet:
    """Parse a dlib metric-learning ResNet ``.dat`` file (cached per process)."""
    p = Path(path) if path is not None else _default_path()
    st = p.stat()
    return _parse_cached(str(p.resolve()), st.st_mtime_ns, st.st_size)


# ---------------------------------------------------------------------------------
# the network of dlib's examples/dnn_face_recognition_ex.cpp


def _expected_pattern() -> tuple[str, list[tuple[int, bool]]]:
    """Pattern ('L'/'T', input side first) of ``anet_type`` and its residual blocks."""
    blocks = ([(32, False)] * 3 + [(64, True)] + [(64, False)] * 3
              + [(128, True)] + [(128, False)] * 2 + [(256, True)] + [(256, False)] * 2
              + [(256, True)])
    pat = "LLLL"                             # con (on the input), affine, relu, max_pool
    for _, down in blocks:
        # tag1, con, affine, relu, con, affine, [tag2, skip1, avg_pool,] add_prev, relu
        pat += "T" + "LLLLL" + ("TTL" if down else "") + "LL"
    pat += "LL"                              # avg_pool_everything, fc_no_bias
    return pat, blocks


class _Affine(nn.Module):
    def __init__(self, lay: Layer):
        super().__init__()
        if lay.kind != "affine_" or lay.ints["mode"] != 0:
            raise AssetError(f"expected a per-channel affine_ layer, found {lay.kind}")
        self.gamma = nn.Parameter(torch.from_numpy(lay.arrays["gamma"].copy()).view(1, -1, 1, 1))
        self.beta = nn.Parameter(torch.from_numpy(lay.arrays["beta"].copy()).view(1, -1, 1, 1))

    def forward(self, x):
        return torch.addcmul(self.beta, x, self.gamma)


def _conv(lay: Layer) -> nn.Conv2d:
    if lay.kind != "con_4":
        raise AssetError(f"expected con_4, found {lay.kind}")
    w = lay.arrays["weight"]
    i = lay.ints
    conv = nn.Conv2d(w.shape[1], w.shape[0], (i["nr"], i["nc"]),
                     stride=(i["stride_y"], i["stride_x"]), padding=(i["pad_y"], i["pad_x"]))
    conv.weight = nn.Parameter(torch.from_numpy(w.copy()))
    conv.bias = nn.Parameter(torch.from_numpy(lay.arrays["bias"].copy()))
    return conv


def _pool_args(lay: Layer):
    i = lay.ints
    return dict(kernel_size=(i["nr"], i["nc"]), stride=(i["stride_y"], i["stride_x"]),
                padding=(i["pad_y"], i["pad_x"]))


def _add_zero_padded(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """dlib's ``tt::add``: elementwise sum, missing elements (channels, rows, cols) = 0."""
    if a.shape == b.shape:
        return a + b
    shape = [max(x, y) for x, y in zip(a.shape, b.shape)]
    out = a.new_zeros(shape)
    out[:, :a.shape[1], :a.shape[2], :a.shape[3]] += a
    out[:, :b.shape[1], :b.shape[2], :b.shape[3]] += b
    return out


class _Block(nn.Module):
    """``ares`` / ``ares_down``: relu(block(x) + x) or relu(block(x) + avg_pool(x))."""

    def __init__(self, lays: list[Layer], down: bool):
        super().__init__()
        self.conv1, self.aff1 = _conv(lays[0]), _Affine(lays[1])
        self.conv2, self.aff2 = _conv(lays[3]), _Affine(lays[4])
        self.down = down
        if down:
            if lays[5].kind != "avg_pool_2":
                raise AssetError("expected avg_pool_2 on the skip branch")
            self.pool = _pool_args(lays[5])
        kinds = [lay.kind for lay in lays]
        want = (["con_4", "affine_", "relu_", "con_4", "affine_"] + (["avg_pool_2"] if down else [])
                + ["add_prev_", "relu_"])
        if kinds != want:
            raise AssetError(f"unexpected residual block layout {kinds}")

    def forward(self, x):
        y = self.aff2(self.conv2(F.relu(self.aff1(self.conv1(x)))))
        skip = F.avg_pool2d(x, **self.pool) if self.down else x
        return F.relu(_add_zero_padded(y, skip))


class DlibResNet(nn.Module):
    """dlib's ``anet_type`` (29 conv layers, 128-D output), weights from the .dat file.

    ``forward`` takes float chips (N, 150, 150, 3) RGB in 0..255 (or a uint8 tensor)
    and returns (N, 128) float32 descriptors, exactly what dlib's network outputs.
    """

    def __init__(self, parsed: ParsedNet):
        super().__init__()
        pattern, blocks = _expected_pattern()
        if parsed.pattern != pattern:
            raise AssetError("dlib .dat file does not hold the dnn_face_recognition_ex anet_type network")
        lays = parsed.layers
        self.size = parsed.size
        self.register_buffer("mean", torch.tensor(parsed.mean_rgb, dtype=torch.float32).view(1, 3, 1, 1))
        if [lay.kind for lay in lays[:4]] != ["con_4", "affine_", "relu_", "max_pool_2"]:
            raise AssetError("unexpected stem layout in dlib .dat file")
        self.conv0, self.aff0 = _conv(lays[0]), _Affine(lays[1])
        self.pool0 = _pool_args(lays[3])
        pos = 4
        mods = []
        for _, down in blocks:
            n = 8 if down else 7
            mods.append(_Block(lays[pos:pos + n], down))
            pos += n
        self.blocks = nn.ModuleList(mods)
        gap, fc = lays[pos], lays[pos + 1]
        if gap.kind != "avg_pool_2" or gap.ints["nr"] != 0 or fc.kind not in ("fc_2", "fc_3"):
            raise AssetError("unexpected head layout in dlib .dat file")
        w = fc.arrays["weight"]                 # (inputs, outputs): out = x @ w
        self.fc = nn.Linear(w.shape[0], w.shape[1], bias="bias" in fc.arrays)
        self.fc.weight = nn.Parameter(torch.from_numpy(np.ascontiguousarray(w.T)))
        if "bias" in fc.arrays:
            self.fc.bias = nn.Parameter(torch.from_numpy(fc.arrays["bias"].copy()))

    def forward(self, chips: torch.Tensor) -> torch.Tensor:
        with full_fp32(self.mean.device):
            return self._forward(chips)

    def _forward(self, chips: torch.Tensor) -> torch.Tensor:
        x = chips.to(self.mean.device, torch.float32).permute(0, 3, 1, 2)
        x = (x - self.mean) / 256.0
        x = F.relu(self.aff0(self.conv0(x)))
        x = F.max_pool2d(x, **self.pool0)
        for blk in self.blocks:
            x = blk(x)
        x = x.mean(dim=(2, 3))
        return self.fc(x)


def load_dlib_resnet(path: str | os.PathLike | None = None) -> DlibResNet:
    """A fresh :class:`DlibResNet` (eval mode, float32, on :func:`device`)."""
    net = DlibResNet(parse_dat(path))
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net.to(device())


_lock = threading.Lock()


#: CPU threads for the network (``$CROWDGEN_TORCH_THREADS``, default 1). One thread is
#: only ~30% slower than two on an idle 2-core machine and does not collapse when the
#: other core is busy (parallel crowd jobs, renders), where two threads ran 10–100× slower.
CPU_THREADS = int(os.environ.get("CROWDGEN_TORCH_THREADS", "1"))


@functools.lru_cache(maxsize=2)
def _shared_net(key: str | None) -> DlibResNet:
    if device().type == "cpu":
        torch.set_num_threads(max(1, CPU_THREADS))
    return load_dlib_resnet(key)


def descriptors(chips: np.ndarray, batch_size: int = 64,
                path: str | os.PathLike | None = None) -> np.ndarray:
    """128-D dlib face descriptors of aligned 150x150 RGB chips, ``(N, 128)`` float64.

    ``chips``: (N, 150, 150, 3) or (150, 150, 3) uint8, e.g. from
    ``dlib.get_face_chip(img, shape, size=150, padding=0.25)``.
    """
    arr = np.asarray(chips)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[1:] != (CHIP_SIZE, CHIP_SIZE, 3):
        raise ValueError(f"chips must be (N, {CHIP_SIZE}, {CHIP_SIZE}, 3), got {arr.shape}")
    with _lock:
        net = _shared_net(None if path is None else str(path))
    out = np.empty((len(arr), 128), dtype=np.float64)
    dev = net.mean.device
    with torch.inference_mode():
        for i in range(0, len(arr), batch_size):
            x = torch.from_numpy(np.ascontiguousarray(arr[i:i + batch_size])).to(dev)
            out[i:i + len(x)] = net(x).double().cpu().numpy()
    return out
