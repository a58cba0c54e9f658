"""Aggregators and the VPR model: shapes, normalisation, and the properties their papers define."""
import pytest
import torch
import torch.nn.functional as F

from ugna.errors import UgnaError
from ugna.vpr.aggregators import CricaVPR, EigenPlaces, MixVPR, region_bounds, region_tokens
from ugna.vpr.aggregators import AGGREGATORS
from ugna.run.config import resolve_config
from ugna.vpr.model import build_model

pytestmark = pytest.mark.fast  # the fast tier: no renderer fit, no training run


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def test_region_bounds_match_cricavpr_on_a_16x16_grid():
    assert region_bounds(16, 2) == [(0, 8), (8, 16)]
    assert region_bounds(16, 3) == [(0, 5), (5, 11), (11, 16)]


def test_region_tokens_are_global_then_2x2_then_3x3():
    x = torch.rand(2, 4, 6, 6)
    mean = lambda t: t.mean(dim=(-2, -1))  # noqa: E731
    tokens = region_tokens(x, mean)
    xn = F.normalize(x, dim=1)
    assert tokens.shape == (2, 14, 4)
    assert torch.allclose(tokens[:, 0], mean(xn))
    assert torch.allclose(tokens[:, 2], mean(xn[..., 0:3, 3:6]))     # 2x2: top right
    assert torch.allclose(tokens[:, 13], mean(xn[..., 4:6, 4:6]))    # 3x3: bottom right


def test_mixvpr_shapes_and_projections():
    agg = MixVPR(channels=32, feature_hw=(3, 4), dim=64, mix_depth=2, out_rows=4)
    assert agg.channel_proj.weight.shape == (16, 32) and agg.row_proj.weight.shape == (4, 12)
    out = agg(torch.randn(5, 32, 3, 4))
    assert out.shape == (5, 64)
    assert torch.allclose(out.norm(dim=1), torch.ones(5), atol=1e-5)
    with pytest.raises(UgnaError, match="feature map"):
        agg(torch.randn(1, 32, 4, 4))


def test_eigenplaces_is_invariant_to_per_location_scale():
    agg = EigenPlaces(channels=16, dim=32).eval()
    x = torch.rand(3, 16, 4, 5)
    scale = torch.rand(3, 1, 4, 5) * 5 + 0.1  # per-location L2 removes any positive scale
    assert torch.allclose(agg(x), agg(x * scale), atol=1e-5)
    assert agg.gem.p.requires_grad and float(agg.gem.p.detach()) == 3.0


def test_only_cricavpr_descriptors_depend_on_the_batch():
    x = torch.rand(6, 16, 4, 4)
    crica = CricaVPR(16, (4, 4), 32, d_model=16, heads=2, layers=2, ffn=32).eval()
    mix = MixVPR(16, (4, 4), 32).eval()
    with torch.no_grad():
        assert not torch.allclose(crica(x)[:2], crica(x[:2]), atol=1e-4)
        assert torch.allclose(mix(x)[:2], mix(x[:2]), atol=1e-6)
        perm = torch.tensor([3, 0, 5, 1, 4, 2])  # cross-image attention is order-equivariant
        assert torch.allclose(crica(x)[perm], crica(x[perm]), atol=1e-5)
    assert CricaVPR.batch_dependent and not MixVPR.batch_dependent and not EigenPlaces.batch_dependent


def test_cricavpr_needs_a_3x3_map():
    with pytest.raises(UgnaError, match="3x3"):
        CricaVPR(16, (2, 4), 32, d_model=16, heads=2)


@pytest.mark.parametrize("network", AGGREGATORS.names())
def test_models_give_unit_descriptors_and_expose_features(network):
    cfg = resolve_config(network, "tiny").model
    model = build_model(cfg).eval()
    images = torch.randn(3, 3, *cfg.image_size)
    with torch.no_grad():
        fmap = model.features(images)
        desc = model(images)
    assert fmap.shape == (3, model.feature_channels, *model.feature_hw)
    s = model.feature_stride
    assert model.feature_hw == (-(-cfg.image_size[0] // s), -(-cfg.image_size[1] // s))  # ceil
    assert desc.shape == (3, cfg.descriptor_dim)
    assert torch.allclose(desc.norm(dim=1), torch.ones(3), atol=1e-5)
    assert torch.allclose(model.aggregate(fmap), desc, atol=1e-6)
    assert model.batch_dependent == (network == "cricavpr")


def test_default_descriptors_are_512d():
    for network in AGGREGATORS.names():
        assert resolve_config(network).model.descriptor_dim == 512
