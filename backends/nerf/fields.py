"""The NeRF MLP (Mildenhall et al., Fig. 7), with NeRF-W's optional inputs and transient head.

Trunk: `depth` ReLU layers of `width` on the encoded position, the encoded position
concatenated again after ``depth // 2`` layers (the paper's skip at layer 4 of 8). Density:
one linear unit on the trunk, softplus (DFNet / NeRF-W) or ReLU (Mildenhall et al.). Colour: a
linear feature of the trunk, concatenated with the encoded direction (and the appearance code
for NeRF-H), one ReLU layer of ``width // 2``, sigmoid. Transient head (NeRF-H only): the
feature and the transient code -> `transient_depth` ReLU layers of `transient_width` ->
transient density (softplus), colour (sigmoid) and uncertainty beta (softplus).

Outputs are packed in one tensor so that masked evaluation scatters once:
``[sigma, r, g, b]`` or, with the transient head, ``[sigma, r, g, b, sigma_t, r_t, g_t, b_t, beta]``.
"""
from __future__ import annotations

import functools

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


STATIC_CHANNELS = 4
TRANSIENT_CHANNELS = 9
TRANSIENT_DENSITY_BIAS = -4.0
"""Initial bias of the transient density: with softplus(0) = 0.69 per unit length the transient
field would start as a fog in front of every camera and explain the images before the static
field has any geometry (seen: NeRF-H surfaces at 0.3-0.4x their depth); it starts empty instead,
so the static scene is learned first and the transient head takes what it cannot explain."""


@dataclass(frozen=True)
class FieldShape:
    """Sizes of one `NerfMLP`."""

    depth: int
    width: int
    pos_dim: int
    dir_dim: int
    app_dim: int = 0
    transient_dim: int = 0
    transient_depth: int = 4
    transient_width: int = 64
    density_activation: str = "softplus"
    density_bias_init: float = 0.0


class NerfMLP(nn.Module):
    """One NeRF network (coarse or fine); see the module docstring.

    Inputs that are constant along a ray (encoded direction, appearance and transient codes)
    are given per ray and enter through the per-ray part of their layer's weight, gathered to
    the points afterwards: the same function as concatenating them to every point, with less
    work. Likewise the skip layer multiplies trunk and encoding separately (`SplitLinear`).
    """

    def __init__(self, shape: FieldShape):
        super().__init__()
        self.shape = shape
        w = shape.width
        self.skip = shape.depth // 2
        self.trunk = nn.ModuleList(
            [SplitLinear(shape.pos_dim, 0, w)]
            + [SplitLinear(w, shape.pos_dim if i == self.skip else 0, w) for i in range(1, shape.depth)])
        self.sigma = nn.Linear(w, 1)
        if shape.density_bias_init:
            nn.init.constant_(self.sigma.bias, shape.density_bias_init)
        self.feature = nn.Linear(w, w)
        self.colour = SplitLinear(w, shape.dir_dim + shape.app_dim, w // 2)
        self.rgb = nn.Linear(w // 2, 3)
        self.transient = _TransientHead(shape) if shape.transient_dim else None

    @property
    def channels(self) -> int:
        return TRANSIENT_CHANNELS if self.transient is not None else STATIC_CHANNELS

    def forward(self, x_enc: torch.Tensor, rows: torch.Tensor, d_enc: torch.Tensor,
                app: torch.Tensor | None = None, transient: torch.Tensor | None = None,
                noise_std: float = 0.0, generator: torch.Generator | None = None,
                with_transient: bool = True) -> torch.Tensor:
        """x_enc [P, pos_dim] encoded points, rows [P] long: the ray of each point; per ray:
        d_enc [R, dir_dim], app [R, app_dim], transient [R, transient_dim] -> packed outputs
        [P, channels] (float32), [P, 4] when `with_transient` is False. `noise_std` perturbs
        the raw density (training regulariser)."""
        h = self._trunk(x_enc)
        sigma = self._density(self.sigma(h).float(), noise_std, generator)  # [P, 1]
        feat = self.feature(h)
        per_ray = torch.cat([d_enc, app], dim=-1) if self.shape.app_dim else d_enc  # [R, D]
        hidden = self.colour(feat, per_ray, rows, act="relu")
        rgb = torch.sigmoid(self.rgb(hidden).float())
        if self.transient is None or not with_transient:
            return torch.cat([sigma, rgb], dim=-1)
        return torch.cat([sigma, rgb, self.transient(feat, transient, rows)], dim=-1)

    def density(self, x_enc: torch.Tensor) -> torch.Tensor:
        """Static density only: x_enc [P, pos_dim] -> [P] (float32)."""
        return self._density(self.sigma(self._trunk(x_enc)).float(), 0.0, None)[:, 0]

    def _trunk(self, x_enc: torch.Tensor) -> torch.Tensor:
        h = self.trunk[0](x_enc, act="relu")
        for i, layer in enumerate(self.trunk[1:], start=1):
            h = layer(h, x_enc if i == self.skip else None, act="relu")
        return h

    def _density(self, raw: torch.Tensor, noise_std: float, generator) -> torch.Tensor:
        if noise_std > 0:
            raw = raw + noise_std * torch.randn(raw.shape, generator=generator, device=raw.device)
        return F.softplus(raw) if self.shape.density_activation == "softplus" else F.relu(raw)


class SplitLinear(nn.Module):
    """``Linear(a + b, out)`` applied to ``cat([x, y])`` without building the concatenation.

    `y` is either per point (``rows`` None) or per ray, gathered to the points by ``rows``
    after its product (the cheap order when many points share a ray). It gathers with
    ``index_select`` (faster on CPU than ``y[rows]``) and, in float32, adds the per-ray part
    inside the matrix product (``addmm``). One weight
    [out, a + b] and one bias, exactly as the concatenated Linear has.
    """

    def __init__(self, a: int, b: int, out: int):
        super().__init__()
        self.a = a
        self.linear = nn.Linear(a + b, out)

    def forward(self, x: torch.Tensor, y: torch.Tensor | None = None,
                rows: torch.Tensor | None = None, act: str = "none") -> torch.Tensor:
        """`act`: "none" or "relu", applied to the output."""
        w, bias = self.linear.weight, self.linear.bias
        fused = _fused_inference(x)
        if y is None:
            if fused:
                return torch.ops.mkldnn._linear_pointwise(x, w.to(x.dtype), bias.to(x.dtype), act, [], "")
            return _act(F.linear(x, w, bias), act)
        y_part = F.linear(y, w[:, self.a:], bias)
        if rows is not None:
            y_part = y_part.index_select(0, rows)
        if fused:
            out = torch.ops.mkldnn._linear_pointwise.binary(x, y_part.to(x.dtype),
                                                             w[:, : self.a].to(x.dtype), None, "add")
        elif y_part.dtype == x.dtype:  # the add inside the GEMM (C = y_part + x W^T)
            out = torch.addmm(y_part, x, w[:, : self.a].t())
        else:
            out = F.linear(x, w[:, : self.a]) + y_part
        return _act(out, act)


def _act(x: torch.Tensor, act: str) -> torch.Tensor:
    """`act` applied to a fresh product: ReLU in place on float32 (no new tensor), out of
    place on reduced precision (where the in-place kernel is the slower one)."""
    if act != "relu":
        return x
    return F.relu_(x) if x.dtype == torch.float32 else F.relu(x)


def _fused_inference(x: torch.Tensor) -> bool:
    """Whether a layer runs as one oneDNN kernel (linear + ReLU, or linear + the per-ray add):
    on bf16 tensors without gradients on a CPU where `cpu_bf16` (renders; the same arithmetic
    as the plain ops up to rounding). Training, fp32 and bf16 without the kernels keep the
    plain ops."""
    return (x.dtype == torch.bfloat16 and not torch.is_grad_enabled()
            and x.device.type == "cpu" and (cpu_bf16() if _FUSED is None else _FUSED))


_FUSED: bool | None = None
"""Force the fused kernels on or off (tests compare both); None: where `cpu_bf16`."""

_LOW_DTYPES = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def mlp_dtype(precision: str) -> torch.dtype | None:
    """The reduced dtype the MLPs run in (under autocast) for a resolved precision ("fp32" |
    "bf16" | "fp16", `precision.Choice`), or None for float32. Positional encodings and
    compositing stay float32 whatever it is."""
    return _LOW_DTYPES[precision]


@functools.cache
def cpu_bf16() -> bool:
    """Whether this CPU runs oneDNN's fused bf16 kernels (native bf16: AVX-512 BF16 / AMX),
    probed once with a real fused linear + ReLU. Where it cannot (e.g. AVX2-only CPUs: oneDNN
    refuses the primitive), bf16 still runs, through the plain (emulated) ops; whether bf16
    is used at all is measured (`backends.nerf.precision`)."""
    try:
        x = torch.ones(2, 4, dtype=torch.bfloat16)
        w = torch.ones(3, 4, dtype=torch.bfloat16)
        torch.ops.mkldnn._linear_pointwise(x, w, torch.zeros(3, dtype=torch.bfloat16), "relu",
                                           [], "")
        return bool(torch.backends.mkldnn.is_available())
    except (AttributeError, RuntimeError):
        return False


class _TransientHead(nn.Module):
    """NeRF-W's transient MLP: [feature, transient code] -> sigma_t, rgb_t, beta."""

    def __init__(self, shape: FieldShape):
        super().__init__()
        self.first = SplitLinear(shape.width, shape.transient_dim, shape.transient_width)
        self.body = nn.ModuleList([nn.Linear(shape.transient_width, shape.transient_width)
                                   for _ in range(shape.transient_depth - 1)])
        self.out = nn.Linear(shape.transient_width, 5)
        with torch.no_grad():  # the transient field starts (nearly) empty: softplus(-4) = 0.018
            self.out.bias[0] = TRANSIENT_DENSITY_BIAS

    def forward(self, feat: torch.Tensor, code: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """feat [P, W], code [R, T] per ray, rows [P] -> [P, 5] (sigma_t, rgb_t, beta)."""
        h = self.first(feat, code, rows, act="relu")
        for layer in self.body:
            h = F.relu(layer(h))
        out = self.out(h).float()
        return torch.cat([F.softplus(out[:, :1]), torch.sigmoid(out[:, 1:4]),
                          F.softplus(out[:, 4:5])], dim=-1)
