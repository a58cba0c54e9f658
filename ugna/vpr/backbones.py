"""CNN trunks for the feature map: ResNet-18/50 (torchvision's module names) and a small CNN.

Every trunk has the same five stages, ``stem`` (conv1, bn1, relu[, maxpool]) and ``layer1`` ..
``layer4``, with output strides 4 (ResNet stem) or 2 (small stem), then 4, 8, 16, 32. A trunk is
cut after a chosen stage (later stages are not built), exposes `out_channels` and `stride` of its
feature map, and can freeze the stages before `train_from` (their BatchNorm layers stay in eval
mode). The ResNets use torchvision's parameter names (``conv1``, ``bn1``, ``layer1.0.conv1``,
``layer1.0.downsample.0``...), so a torchvision state dict saved by a user loads with
`load_weights` (keys of stages that were cut, and ``fc.*``, are ignored and reported).
torchvision itself is not used (no CPU build beside torch 2.13, see STACK.md).
"""
from __future__ import annotations

from pathlib import Path

from torch import Tensor, nn

from ugna.data.files import load_torch
from ugna.errors import UgnaError
from ugna.vpr.config import STAGES, TrunkConfig


def conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


def conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """ResNet-18/34 block: two 3x3 convolutions and a residual connection."""

    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv3x3(cin, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W]
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class Bottleneck(nn.Module):
    """ResNet-50 block (torchvision's v1.5: the stride sits on the 3x3 convolution)."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv1x1(cin, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, planes * self.expansion)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:  # x: [B, C, H, W]
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + identity)


class Backbone(nn.Module):
    """A trunk cut after `stage`; stages before `train_from` are frozen.

    Subclasses build their stage modules as attributes named like torchvision's and list them
    in `_stage_modules`; `forward` runs the built stages in order and returns the feature map.
    """

    out_channels: int
    stride: int

    def __init__(self, stage: str):
        super().__init__()
        self.stage = stage
        self.stage_names = STAGES[:STAGES.index(stage) + 1]
        self._frozen: tuple[str, ...] = ()

    def _stage_modules(self, name: str) -> list[nn.Module]:
        raise NotImplementedError

    def forward(self, x: Tensor) -> Tensor:  # x: [B, 3, H, W] -> [B, out_channels, H/s, W/s]
        for name in self.stage_names:
            for module in self._stage_modules(name):
                x = module(x)
        return x

    def freeze_before(self, train_from: str) -> None:
        """Freeze every stage before `train_from` (no gradients, BatchNorm statistics fixed)."""
        self._frozen = STAGES[:STAGES.index(train_from)]
        for name in self._frozen:
            for module in self._stage_modules(name):
                module.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True) -> "Backbone":
        super().train(mode)
        for name in self._frozen:
            for module in self._stage_modules(name):
                module.eval()
        return self


def _init_weights(module: nn.Module) -> None:
    """torchvision's initialisation: Kaiming-normal (fan_out) convolutions, BN weight 1 bias 0."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


class ResNet(Backbone):
    """ResNet-18 (BasicBlock, [2, 2, 2, 2]) or ResNet-50 (Bottleneck, [3, 4, 6, 3])."""

    def __init__(self, block: type[nn.Module], layers: tuple[int, ...], stage: str = "layer4"):
        super().__init__(stage)
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self._cin, channels, self.stride = 64, 64, 4
        for i, n_blocks in enumerate(layers, start=1):
            if f"layer{i}" not in self.stage_names:
                break
            stride = 1 if i == 1 else 2
            setattr(self, f"layer{i}", self._make_layer(block, 64 * 2 ** (i - 1), n_blocks, stride))
            channels, self.stride = self._cin, self.stride * stride
        self.out_channels = channels
        _init_weights(self)

    def _make_layer(self, block, planes: int, n_blocks: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self._cin != planes * block.expansion:
            downsample = nn.Sequential(conv1x1(self._cin, planes * block.expansion, stride),
                                       nn.BatchNorm2d(planes * block.expansion))
        blocks = [block(self._cin, planes, stride, downsample)]
        self._cin = planes * block.expansion
        blocks += [block(self._cin, planes) for _ in range(n_blocks - 1)]
        return nn.Sequential(*blocks)

    def _stage_modules(self, name: str) -> list[nn.Module]:
        if name == "stem":
            return [self.conv1, self.bn1, self.relu, self.maxpool]
        return [getattr(self, name)]


def _conv_bn_relu(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [conv3x3(cin, cout, stride), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


class SmallCNN(Backbone):
    """A fast 4-stage CNN: a stride-2 stem, then per stage a stride-2 and a stride-1 3x3 conv."""

    def __init__(self, widths: tuple[int, ...] = (32, 64, 128, 256), stage: str = "layer3"):
        super().__init__(stage)
        stem = max(8, widths[0] // 2)
        self.conv1 = conv3x3(3, stem, stride=2)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        cin, self.stride = stem, 2
        for i, width in enumerate(widths, start=1):
            if f"layer{i}" not in self.stage_names:
                break
            setattr(self, f"layer{i}", nn.Sequential(*_conv_bn_relu(cin, width, 2),
                                                     *_conv_bn_relu(width, width, 1)))
            cin, self.stride = width, self.stride * 2
        self.out_channels = cin
        _init_weights(self)

    def _stage_modules(self, name: str) -> list[nn.Module]:
        if name == "stem":
            return [self.conv1, self.bn1, self.relu]
        return [getattr(self, name)]


def build_backbone(cfg: TrunkConfig, load: bool = True) -> Backbone:
    """The trunk `cfg` describes, early stages frozen, ``cfg.weights`` loaded when `load`
    (a resumed or evaluated run skips it: its checkpoint holds the weights)."""
    if cfg.arch == "resnet18":
        net: Backbone = ResNet(BasicBlock, (2, 2, 2, 2), cfg.stage)
    elif cfg.arch == "resnet50":
        net = ResNet(Bottleneck, (3, 4, 6, 3), cfg.stage)
    elif cfg.arch == "small":
        net = SmallCNN(tuple(cfg.widths), cfg.stage)
    else:
        raise UgnaError(f"unknown trunk {cfg.arch!r}; known: resnet18, resnet50, small")
    if cfg.weights and load:
        load_weights(net, cfg.weights)
    net.freeze_before(cfg.train_from)
    return net


def _unwrap(state: object, path: Path) -> dict[str, Tensor]:
    """A plain state dict from a saved file (accepts {'state_dict': ...} and 'module.' prefixes)."""
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise UgnaError(f"{path}: expected a state dict (parameter name -> tensor)")
    return {k.removeprefix("module."): v for k, v in state.items()}


def load_weights(net: Backbone, path: str | Path) -> list[str]:
    """Load local weights into `net` strictly; returns the ignored keys (cut stages, ``fc``).

    Every parameter and buffer of `net` must be in the file with the same shape, and every key
    of the file must belong to `net` or to a stage it cut off (or ``fc``); the error names the
    file and the first offending key.
    """
    path = Path(path)
    if not path.is_file():
        raise UgnaError(f"weights file {path} does not exist")
    state = _unwrap(load_torch(path, "weights file"), path)
    own = net.state_dict()
    cut = tuple(f"{s}." for s in STAGES[1:] if s not in net.stage_names) + ("fc.",)
    unexpected = [k for k in state if k not in own and not k.startswith(cut)]
    if unexpected:
        raise UgnaError(f"{path}: {len(unexpected)} keys that a {type(net).__name__} does not "
                        f"have, e.g. {unexpected[0]!r}")
    ignored = sorted(k for k in state if k not in own)
    kept = {k: v for k, v in state.items() if k in own}
    missing = [k for k in own if k not in kept]
    if missing:
        raise UgnaError(f"{path}: {len(missing)} trunk weights missing, e.g. {missing[0]!r} "
                        f"(is this a {type(net).__name__} state dict?)")
    for k, v in kept.items():
        if v.shape != own[k].shape:
            raise UgnaError(f"{path}: {k!r} has shape {tuple(v.shape)}, the trunk expects "
                            f"{tuple(own[k].shape)}")
    net.load_state_dict(kept, strict=True)
    return ignored
