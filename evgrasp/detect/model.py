"""The grasp detection network of Section V-B: an SSD on a VGG16 backbone with angle classes.

For each default box the heads give C + 1 class scores (C angle bins over 180 degrees plus label 0,
"no grasp", Section V-C) and 4 box offsets (eq. 12).  A width multiplier scales every channel count
so the same architecture trains on a small CPU; ``PAPER`` is the full SSD300.  The backbone is named
in the config (:data:`BACKBONES`, :func:`register_backbone`); the feature-map sizes, and so the
default boxes, come from a forward pass of the built network.
"""
from __future__ import annotations

import dataclasses
import pickle
from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F

from .priors import boxes_per_cell, default_boxes

__all__ = ["DetectorConfig", "PAPER", "CPU", "PRESETS", "BACKBONES", "register_backbone", "VGG16", "GraspSSD",
           "build_detector", "feature_map_sizes", "load_vgg16_weights"]

# VGG16 configuration "D" (Simonyan & Zisserman); 'M' max-pool floor, 'C' max-pool ceil (SSD's pool3).
_VGG16 = (64, 64, "M", 128, 128, "M", 256, 256, 256, "C", 512, 512, 512, "M", 512, 512, 512)
_FC = 1024  # SSD's reduced fc6 / fc7 width
# SSD300 extra layers: (1x1 reduce channels, 3x3 output channels, stride-2 when True else valid 3x3).
_EXTRAS = ((256, 512, True), (128, 256, True), (128, 256, False), (128, 256, False))

BACKBONES: dict = {}  # name -> builder(config) -> backbone module; see register_backbone


def register_backbone(name: str) -> Callable:
    """Decorator: register ``builder(config: DetectorConfig) -> nn.Module`` as the backbone ``name``.

    The module maps (B, config.in_channels, H, W) to a list of source maps, the first of the detector's
    feature maps (the extra blocks add the rest, one per remaining aspect-ratio list), and has
    ``out_channels``: the channel count of each.  Its output sizes come from a forward pass.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a backbone name must be a non-empty string, got {name!r}")
    if name in BACKBONES:
        raise ValueError(f"a backbone named {name!r} is registered already; pick another name")

    def add(builder):
        BACKBONES[name] = builder
        return builder
    return add


@dataclass(frozen=True)
class DetectorConfig:
    """Network, default boxes and input; ``PAPER`` and ``CPU`` are the presets.

    input_hw: network input (height, width) in pixels; frames are resized to it.
    width_mult: multiplier on every channel count (1.0 = VGG16 / SSD300).
    scales: s_1..s_7 default-box scales, fractions of the input side (SSD300: 30..315 px of 300).
    aspect_ratios: per feature map, the extra ratios a (and 1/a).
    batch_norm: BatchNorm after each backbone convolution (helps training from scratch; the paper has none).
    in_channels: channels of the input frames (the merged frame's, 3 for [Frequency, SAE, LIF]).
    backbone: a name in :data:`BACKBONES` ("vgg16", the paper's).
    """
    input_hw: tuple = (300, 300)
    width_mult: float = 1.0
    num_angle_bins: int = 19  # C, Section V-C (after Chu et al.)
    scales: tuple = (0.1, 0.2, 0.37, 0.54, 0.71, 0.88, 1.05)
    aspect_ratios: tuple = ((2,), (2, 3), (2, 3), (2, 3), (2,), (2,))
    variances: tuple = (0.1, 0.2)
    batch_norm: bool = False
    in_channels: int = 3
    backbone: str = "vgg16"

    def __post_init__(self):
        hw = tuple(int(v) for v in self.input_hw)
        if len(hw) != 2 or min(hw) < 64:
            raise ValueError(f"input_hw must be (height, width) with both >= 64 pixels, got {self.input_hw}")
        object.__setattr__(self, "input_hw", hw)
        if not (0 < self.width_mult <= 4):
            raise ValueError(f"width_mult must be in (0, 4], got {self.width_mult}; use 1.0 for the paper's SSD300")
        if int(self.num_angle_bins) < 1:
            raise ValueError(f"num_angle_bins must be >= 1, got {self.num_angle_bins}; the paper uses 19")
        if len(self.aspect_ratios) != 6 or len(self.scales) != 7:
            raise ValueError("need 6 aspect-ratio lists (one per feature map) and 7 scales s_1..s_7")
        if any(b <= a for a, b in zip(self.scales, self.scales[1:])) or self.scales[0] <= 0:
            raise ValueError(f"scales must be positive and increasing, got {self.scales}")
        if any(a <= 1 for ars in self.aspect_ratios for a in ars):
            raise ValueError(f"aspect ratios must be > 1 (1/a is added automatically), got {self.aspect_ratios}")
        if len(self.variances) != 2 or min(self.variances) <= 0:
            raise ValueError(f"variances must be two positive numbers, got {self.variances}")
        if self.in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {self.in_channels}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; choose one of {sorted(BACKBONES)} or register it "
                             "with evgrasp.detect.model.register_backbone first")

    @property
    def num_classes(self) -> int:
        """C + 1 labels: 0 = no grasp, 1..C angle bins."""
        return self.num_angle_bins + 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DetectorConfig":
        """The config of ``to_dict`` (a checkpoint's); keys it lacks take their defaults (older ones: "vgg16")."""
        d = dict(d)
        for k in ("input_hw", "scales", "variances"):
            if k in d:
                d[k] = tuple(d[k])
        if "aspect_ratios" in d:
            d["aspect_ratios"] = tuple(tuple(a) for a in d["aspect_ratios"])
        return cls(**d)


def _ch(c: int, mult: float) -> int:
    return max(4, int(round(c * mult)))


class L2Norm(nn.Module):
    """Channel-wise L2 normalisation with a learned per-channel scale (SSD's conv4_3 norm, init 20)."""

    def __init__(self, channels: int, scale: float = 20.0):
        super().__init__()
        self.weight = nn.Parameter(torch.full((channels,), float(scale)))

    def forward(self, x):
        return F.normalize(x, dim=1, eps=1e-10) * self.weight[None, :, None, None]


def _bn(config: DetectorConfig, c: int) -> nn.Module:
    return nn.BatchNorm2d(c) if config.batch_norm else nn.Identity()


@register_backbone("vgg16")
class VGG16(nn.Module):
    """SSD's VGG16: configuration D, ceil-mode pool3, pool5 3x3/1, atrous conv6, 1x1 conv7.

    forward(x (B, C_in, H, W)) -> [conv4_3 L2-normalised, conv7]; out_channels accordingly.
    """

    def __init__(self, config: DetectorConfig):
        super().__init__()
        m = config.width_mult
        layers, c_in, self._conv4_3_end = [], config.in_channels, None
        for v in _VGG16:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            elif v == "C":
                layers.append(nn.MaxPool2d(2, 2, ceil_mode=True))
            else:
                c = _ch(v, m)
                layers.append(nn.Conv2d(c_in, c, 3, padding=1))
                if config.batch_norm:
                    layers.append(nn.BatchNorm2d(c))
                layers.append(nn.ReLU(inplace=True))
                c_in = c
                if sum(isinstance(x, nn.Conv2d) for x in layers) == 10 and self._conv4_3_end is None:
                    self._conv4_3_end = len(layers)  # conv4_3's ReLU
        c4 = c_in
        fc = _ch(_FC, m)
        layers.append(nn.MaxPool2d(3, 1, padding=1))  # pool5
        layers.append(nn.Conv2d(c_in, fc, 3, padding=6, dilation=6))  # conv6 (atrous fc6)
        if config.batch_norm:
            layers.append(nn.BatchNorm2d(fc))
        layers.append(nn.ReLU(inplace=True))
        layers.append(nn.Conv2d(fc, fc, 1))  # conv7 (fc7)
        if config.batch_norm:
            layers.append(nn.BatchNorm2d(fc))
        layers.append(nn.ReLU(inplace=True))
        self.layers = nn.ModuleList(layers)
        self.l2norm = L2Norm(c4)
        self.out_channels = (c4, fc)

    def forward(self, x: torch.Tensor) -> list:
        sources = []
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i + 1 == self._conv4_3_end:
                sources.append(self.l2norm(x))
        return sources + [x]


PAPER = DetectorConfig()
# Native 4:3 aspect at 2/3 of the DAVIS240 resolution, 1/4 width, BatchNorm: trains on two CPU cores.
CPU = dataclasses.replace(PAPER, input_hw=(120, 160), width_mult=0.25, batch_norm=True,
                          scales=(0.08, 0.16, 0.32, 0.48, 0.64, 0.8, 0.96))
PRESETS = {"paper": PAPER, "cpu": CPU}


@torch.no_grad()
def _output_hw(module: nn.Module, channels: int, hw: tuple) -> list:
    """[(h, w), ...] of module's output map(s) for one (1, channels, *hw) zero input, by a forward pass."""
    was_training = module.training
    module.eval()  # BatchNorm reads, and does not update, its running statistics
    try:
        out = module(torch.zeros(1, channels, *hw))
    finally:
        module.train(was_training)
    return [tuple(int(v) for v in o.shape[-2:]) for o in (out if isinstance(out, (list, tuple)) else [out])]


class GraspSSD(nn.Module):
    """SSD on a named backbone; forward(x (B, in_channels, H, W)) -> (loc (B, P, 4), conf (B, P, C + 1)).

    feature_hw: ((h, w), ...) of the source maps, measured by a forward pass; priors: their default boxes.
    """

    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = config
        m = config.width_mult
        self.backbone = BACKBONES[config.backbone](config)
        src_ch = list(self.backbone.out_channels)
        sizes = _output_hw(self.backbone, config.in_channels, config.input_hw)
        n_extras = len(config.aspect_ratios) - len(src_ch)
        if len(sizes) != len(src_ch) or not 0 <= n_extras <= len(_EXTRAS):
            raise ValueError(f"backbone {config.backbone!r} gives {len(sizes)} maps ({len(src_ch)} out_channels); the "
                             f"config's {len(config.aspect_ratios)} feature maps need {len(config.aspect_ratios) - 4}"
                             f" to {len(config.aspect_ratios)} of them, one out_channels entry each")
        extras, c_in = [], src_ch[-1]
        for c_mid, c_out, stride2 in _EXTRAS[:n_extras]:
            c_mid, c_out = _ch(c_mid, m), _ch(c_out, m)
            # SSD300's last two blocks are valid 3x3 convolutions; one that would leave nothing is stride 2 instead
            valid = not stride2 and min(sizes[-1]) >= 3
            block = nn.Sequential(
                nn.Conv2d(c_in, c_mid, 1), _bn(config, c_mid), nn.ReLU(inplace=True),
                nn.Conv2d(c_mid, c_out, 3, stride=1 if valid else 2, padding=0 if valid else 1), _bn(config, c_out),
                nn.ReLU(inplace=True))
            sizes += _output_hw(block, c_in, sizes[-1])
            extras.append(block)
            c_in = c_out
            src_ch.append(c_out)
        self.extras = nn.ModuleList(extras)
        if min(min(s) for s in sizes) < 1:
            raise ValueError(f"input_hw {config.input_hw} is too small for the feature maps {sizes}")
        self.feature_hw = tuple(sizes)

        nb = boxes_per_cell(config.aspect_ratios)
        self.loc = nn.ModuleList(nn.Conv2d(c, a * 4, 3, padding=1) for c, a in zip(src_ch, nb))
        self.conf = nn.ModuleList(nn.Conv2d(c, a * config.num_classes, 3, padding=1) for c, a in zip(src_ch, nb))
        self.register_buffer("priors", default_boxes(self.feature_hw, config.scales, config.aspect_ratios),
                             persistent=False)
        self._init_weights()
        self.register_load_state_dict_pre_hook(_rename_legacy_keys)

    def _init_weights(self):
        for mod in self.modules():
            if isinstance(mod, nn.Conv2d):
                nn.init.kaiming_normal_(mod.weight, nonlinearity="relu")
                nn.init.zeros_(mod.bias)
        for head in list(self.loc) + list(self.conf):
            nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)

    def sources(self, x: torch.Tensor) -> list:
        """The source maps [(B, C_k, h_k, w_k), ...] the heads read (sizes ``feature_hw``)."""
        sources = list(self.backbone(x))
        x = sources[-1]
        for block in self.extras:
            x = block(x)
            sources.append(x)
        return sources

    def forward(self, x: torch.Tensor):
        sources = self.sources(x)
        b = x.shape[0]
        loc = torch.cat([h(s).permute(0, 2, 3, 1).reshape(b, -1, 4) for h, s in zip(self.loc, sources)], 1)
        conf = torch.cat([h(s).permute(0, 2, 3, 1).reshape(b, -1, self.config.num_classes)
                          for h, s in zip(self.conf, sources)], 1)
        return loc, conf


def _rename_legacy_keys(module, state_dict, prefix, *args):
    """Checkpoints written before the backbone was a config field name VGG16's layers ``vgg.*`` and ``l2norm.*``."""
    if module.config.backbone != "vgg16":
        return
    for old, new in (("vgg.", "backbone.layers."), ("l2norm.", "backbone.l2norm.")):
        for k in [k for k in state_dict if k.startswith(prefix + old)]:
            state_dict[prefix + new + k[len(prefix + old):]] = state_dict.pop(k)


def feature_map_sizes(config: DetectorConfig) -> tuple:
    """((h, w), ...) of the source maps of ``config``'s network (SSD300: 38, 19, 10, 5, 3, 1), by a forward pass."""
    return GraspSSD(config).feature_hw


def build_detector(config: DetectorConfig, vgg_weights=None) -> GraspSSD:
    """Build the network; ``vgg_weights``: optional path to an ImageNet VGG16 state dict (see
    :func:`load_vgg16_weights`).  Raises ``ValueError`` / ``TypeError`` on bad input."""
    if isinstance(config, str):
        if config not in PRESETS:
            raise ValueError(f"unknown detector preset {config!r}; choose one of {sorted(PRESETS)}")
        config = PRESETS[config]
    if not isinstance(config, DetectorConfig):
        raise TypeError(f"build_detector needs a DetectorConfig or a preset name, got {type(config).__name__}")
    net = GraspSSD(config)
    if vgg_weights is not None:
        load_vgg16_weights(net, vgg_weights)
    return net


def _vgg_source_tensors(state: dict) -> list:
    """Ordered (weight, bias) pairs of the 13 convolutions + fc6 + fc7 from a VGG16 state dict.

    Accepts torchvision's ``vgg16`` / ``vgg16_bn`` layout (``features.N.*``, ``classifier.{0,3}.*``,
    fc6 / fc7 decimated to SSD's atrous 1024-channel conv6 / conv7 as in the SSD paper) and
    ssd.pytorch's ``vgg16_reducedfc`` layout (``N.weight`` with conv6 / conv7 already reduced).
    """
    if any(k.startswith("features.") for k in state):
        convs = sorted({int(k.split(".")[1]) for k in state if k.startswith("features.") and k.endswith("weight")
                        and state[k].ndim == 4})
        pairs = [(state[f"features.{i}.weight"], state[f"features.{i}.bias"]) for i in convs]
        if "classifier.0.weight" in state and "classifier.3.weight" in state:
            w6 = state["classifier.0.weight"].reshape(4096, 512, 7, 7)[::4, :, ::3, ::3]
            b6 = state["classifier.0.bias"][::4]
            w7 = state["classifier.3.weight"][::4, ::4].reshape(1024, 1024, 1, 1)
            b7 = state["classifier.3.bias"][::4]
            pairs += [(w6, b6), (w7, b7)]
        return pairs
    idx = sorted({int(k.split(".")[0]) for k in state if k.split(".")[0].isdigit() and k.endswith("weight")})
    return [(state[f"{i}.weight"], state[f"{i}.bias"]) for i in idx]


def load_torch_file(path, what: str, weights_only: bool = True, map_location="cpu"):
    """``torch.load(path)``; a file that is not one torch wrote is a ValueError naming ``what`` was
    expected (a checkpoint, a state dict), not an unpickling traceback."""
    try:
        return torch.load(path, map_location=map_location, weights_only=weights_only)
    except (pickle.UnpicklingError, EOFError, KeyError, RuntimeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not {what} ({type(e).__name__}: {str(e).splitlines()[0][:80] if str(e) else ''})"
                         ) from None


def load_vgg16_weights(net: GraspSSD, path_or_state) -> int:
    """Copy ImageNet VGG16 weights into the backbone; returns the number of layers loaded.

    Only for ``width_mult == 1`` and 3 input channels (the shapes must match); raises ValueError otherwise.
    """
    state = load_torch_file(path_or_state, "a VGG16 state dict (torchvision or ssd.pytorch layout)") \
        if not isinstance(path_or_state, dict) else path_or_state
    pairs = _vgg_source_tensors(state)
    if net.config.backbone != "vgg16":
        raise ValueError(f"VGG16 weights fit the vgg16 backbone only, not {net.config.backbone!r}")
    convs = [m for m in net.backbone.layers if isinstance(m, nn.Conv2d)]
    if len(pairs) < 13:
        raise ValueError(f"{path_or_state}: found {len(pairs)} convolution layers, expected VGG16's 13 (+ fc6, fc7)")
    for conv, (w, b) in zip(convs, pairs):
        if tuple(w.shape) != tuple(conv.weight.shape):
            raise ValueError(f"VGG16 weight of shape {tuple(w.shape)} does not fit layer {tuple(conv.weight.shape)}; "
                             "ImageNet weights need width_mult=1.0 and in_channels=3")
        with torch.no_grad():
            conv.weight.copy_(w)
            conv.bias.copy_(b)
    return min(len(convs), len(pairs))
