"""Trunks: torchvision weights load strictly, cuts and strides, frozen stages stay frozen."""
import pytest
import torch

from ugna.errors import UgnaError
from ugna.vpr.backbones import build_backbone, load_weights
from ugna.vpr.config import TrunkConfig


def torchvision_resnet_shapes(block: str, layers: tuple[int, ...]) -> dict[str, tuple]:
    """Key -> shape of torchvision's ``resnet18()`` / ``resnet50()`` state dict, written out
    from torchvision's layout (independently of ugna's code)."""
    shapes: dict[str, tuple] = {}

    def bn(prefix: str, c: int) -> None:
        for name in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.{name}"] = (c,)
        shapes[f"{prefix}.num_batches_tracked"] = ()

    shapes["conv1.weight"] = (64, 3, 7, 7)
    bn("bn1", 64)
    expansion = 1 if block == "basic" else 4
    cin = 64
    for i, n_blocks in enumerate(layers):
        planes = 64 * 2 ** i
        for b in range(n_blocks):
            p = f"layer{i + 1}.{b}"
            if block == "basic":
                shapes[f"{p}.conv1.weight"] = (planes, cin, 3, 3)
                shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
                convs = 2
            else:
                shapes[f"{p}.conv1.weight"] = (planes, cin, 1, 1)
                shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
                shapes[f"{p}.conv3.weight"] = (planes * 4, planes, 1, 1)
                convs = 3
            for k in range(1, convs + 1):
                bn(f"{p}.bn{k}", planes * 4 if k == 3 else planes)
            if b == 0 and (i > 0 or cin != planes * expansion):
                shapes[f"{p}.downsample.0.weight"] = (planes * expansion, cin, 1, 1)
                bn(f"{p}.downsample.1", planes * expansion)
            cin = planes * expansion
    shapes["fc.weight"] = (1000, 512 * expansion)
    shapes["fc.bias"] = (1000,)
    return shapes


def random_state(shapes: dict[str, tuple]) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {k: torch.tensor(7) if k.endswith("num_batches_tracked") else torch.randn(s, generator=g)
            for k, s in shapes.items()}


@pytest.mark.parametrize("arch,block,layers,n_keys", [
    ("resnet18", "basic", (2, 2, 2, 2), 122), ("resnet50", "bottleneck", (3, 4, 6, 3), 320)])
def test_torchvision_state_dict_loads_strictly(tmp_path, arch, block, layers, n_keys):
    state = random_state(torchvision_resnet_shapes(block, layers))
    assert len(state) == n_keys  # torchvision's own count for this model
    path = tmp_path / f"{arch}.pth"
    torch.save(state, path)
    net = build_backbone(TrunkConfig(arch=arch, stage="layer4", weights=str(path)))
    own = net.state_dict()
    assert set(own) == set(state) - {"fc.weight", "fc.bias"}
    for k, v in own.items():
        assert torch.equal(v, state[k]), k


def test_cut_trunk_ignores_cut_stages_and_fc(tmp_path):
    state = random_state(torchvision_resnet_shapes("bottleneck", (3, 4, 6, 3)))
    path = tmp_path / "r50.pth"
    torch.save({"state_dict": {f"module.{k}": v for k, v in state.items()}}, path)
    net = build_backbone(TrunkConfig(arch="resnet50", stage="layer3"))
    ignored = load_weights(net, path)
    assert ignored and all(k.startswith(("layer4.", "fc.")) for k in ignored)
    assert torch.equal(net.layer3[5].conv3.weight, state["layer3.5.conv3.weight"])


def test_bad_weights_are_clear_errors(tmp_path):
    state = random_state(torchvision_resnet_shapes("basic", (2, 2, 2, 2)))
    net = build_backbone(TrunkConfig(arch="resnet18", stage="layer4"))
    bad_shape = dict(state, **{"layer2.0.conv1.weight": torch.zeros(1, 1, 3, 3)})
    missing = {k: v for k, v in state.items() if k != "layer1.1.bn2.running_var"}
    foreign = dict(state, **{"head.weight": torch.zeros(3)})
    for name, sd, needle in (("shape", bad_shape, "layer2.0.conv1.weight"),
                             ("missing", missing, "layer1.1.bn2.running_var"),
                             ("foreign", foreign, "head.weight")):
        torch.save(sd, tmp_path / f"{name}.pth")
        with pytest.raises(UgnaError, match=needle.replace(".", r"\.")):
            load_weights(net, tmp_path / f"{name}.pth")
    with pytest.raises(UgnaError, match="does not exist"):
        load_weights(net, tmp_path / "nope.pth")


@pytest.mark.parametrize("arch,stage,channels,stride", [
    ("resnet18", "layer3", 256, 16), ("resnet18", "layer4", 512, 32), ("resnet50", "layer2", 512, 8),
    ("resnet50", "layer3", 1024, 16), ("small", "layer3", 64, 16), ("small", "layer4", 128, 32)])
def test_feature_map_channels_and_stride(arch, stage, channels, stride):
    net = build_backbone(TrunkConfig(arch=arch, stage=stage, widths=(16, 32, 64, 128))).eval()
    with torch.no_grad():
        out = net(torch.zeros(1, 3, 64, 96))
    assert (net.out_channels, net.stride) == (channels, stride)
    assert tuple(out.shape) == (1, channels, 64 // stride, 96 // stride)
    later = {"layer3": "layer4", "layer2": "layer3"}.get(stage)
    assert later is None or not hasattr(net, later)  # cut stages are not built


def test_frozen_stages_keep_weights_and_bn_statistics(tmp_path):
    path = tmp_path / "r18.pth"
    torch.save(random_state(torchvision_resnet_shapes("basic", (2, 2, 2, 2))), path)
    net = build_backbone(TrunkConfig(arch="resnet18", stage="layer3", weights=str(path),
                                     train_from="layer2"))
    frozen_before = {k: v.clone() for k, v in net.state_dict().items() if k.startswith(("bn1", "layer1"))}
    net.train()
    assert not net.bn1.training and not net.layer1[0].bn1.training and net.layer2[0].bn1.training
    assert all(not p.requires_grad for p in net.layer1.parameters())
    assert all(p.requires_grad for p in net.layer2.parameters())
    net(torch.randn(2, 3, 64, 64)).sum().backward()
    assert net.conv1.weight.grad is None and net.layer2[0].conv1.weight.grad is not None
    for k, v in frozen_before.items():
        assert torch.equal(net.state_dict()[k], v), k


def test_freezing_random_weights_is_refused():
    with pytest.raises(UgnaError, match="--weights PATH or set --train-from stem"):
        TrunkConfig(train_from="layer3").validate()
