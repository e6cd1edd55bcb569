"""The action-field network: ResNet-18 encoder, progressive decoder, three heads.

The encoder's attribute names are torchvision's ``resnet18`` names (conv1,
bn1, layer1..layer4, each block conv1/bn1/conv2/bn2/downsample), so a state
dict saved from torchvision loads with ``load_backbone_weights``; nothing
is ever downloaded.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from drivers.errors import ConfigError, PolicyError
from policies.geometry import D_OFFSET, D_SCALE, PAPER_D_B_PX, REFERENCE_WIDTH_PX

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# The height channel: the cloth's height above the table in steps of half a millimetre (a layer is about 1 mm),
# saturating at 12.75 cm; the network reads 2 cm as 1.
HEIGHT_INPUT_UNIT_M = 0.0005
HEIGHT_INPUT_SPAN_M = 0.02


@dataclass(frozen=True)
class NetworkConfig:
    width: int = 128
    height: int = 96
    # The stages at 1/2 and full resolution cost most on a CPU: with
    # (.., 64, 32) and 32-channel heads a 128x96 forward pass took 63 ms on
    # one core of the development machine, with (.., 32, 16) and 16 it took
    # 45 ms (41 ms channels-last), for the 40 ms decision budget.
    decoder_channels: tuple[int, int, int, int, int] = (256, 128, 64, 32, 16)
    score_channels: tuple[int, int, int] = (16, 16, 16)
    angle_hidden: int = 16
    distance_hidden: int = 16
    se_reduction: int = 4
    d_b_px: float | None = None  # None: the paper's 10 px scaled to the width
    d_scale: float = D_SCALE
    d_offset: float = D_OFFSET
    # Alignment to any target: the target mask is an input channel (0 or 255), after the image's RGB.
    target_input: bool = False
    # The cloth's height above the table (from the depth image; height_channel) as an input channel after RGB.
    height_input: bool = False

    def __post_init__(self) -> None:
        # A decoder of other length would silently drop skips (zip stops at the shorter).
        if len(self.decoder_channels) != 5 or len(self.score_channels) != 3:
            raise ConfigError(f"decoder_channels needs 5 widths (one per stage: 1/16, 1/8, 1/4, 1/2, full) and "
                              f"score_channels 3; got {list(self.decoder_channels)} and {list(self.score_channels)}")

    @property
    def in_channels(self) -> int:
        return 3 + int(self.height_input) + int(self.target_input)

    @property
    def d_base_px(self) -> float:
        return self.d_b_px if self.d_b_px is not None else PAPER_D_B_PX * self.width / REFERENCE_WIDTH_PX

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "NetworkConfig":
        d = dict(d)
        for key in ("decoder_channels", "score_channels"):
            if key in d:
                d[key] = tuple(d[key])
        return cls(**d)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Encoder(nn.Module):
    """torchvision's resnet18 without avgpool/fc; returns the stage features."""

    def __init__(self, in_channels: int = 3) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        c1 = self.relu(self.bn1(self.conv1(x)))  # 1/2, 64
        l1 = self.layer1(self.maxpool(c1))  # 1/4, 64
        l2 = self.layer2(l1)  # 1/8, 128
        l3 = self.layer3(l2)  # 1/16, 256
        l4 = self.layer4(l3)  # 1/32, 512
        return [c1, l1, l2, l3, l4]


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class ProgressiveDecoder(nn.Module):
    """Upsample the deepest features and concatenate each shallower stage in turn,
    finishing with the input image itself at full resolution."""

    def __init__(self, channels: tuple[int, int, int, int, int], in_channels: int = 3) -> None:
        super().__init__()
        skips = (256, 128, 64, 64, in_channels)  # l3, l2, l1, c1, image
        blocks = []
        cin = 512
        for skip, cout in zip(skips, channels):
            blocks.append(_conv_bn_relu(cin + skip, cout))
            cin = cout
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = channels[-1]

    def forward(self, feats: list[torch.Tensor], image: torch.Tensor) -> torch.Tensor:
        c1, l1, l2, l3, l4 = feats
        x = l4
        for block, skip in zip(self.blocks, (l3, l2, l1, c1, image)):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        return x


class SEBlock(nn.Module):
    """Squeeze-and-excitation: reweight channels by their global context."""

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        hidden = max(1, channels // reduction)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = F.adaptive_avg_pool2d(x, 1)
        w = torch.sigmoid(self.fc2(F.relu(self.fc1(w))))
        return x * w


class ScoreHead(nn.Module):
    """3 stages of Conv3x3 -> ReLU -> SEBlock, then a linear 1x1 to the score.

    The score is unbounded: labels are coverage changes (small, either sign)
    and the background target is -1.
    """

    def __init__(self, cin: int, channels: tuple[int, int, int], reduction: int) -> None:
        super().__init__()
        stages = []
        for cout in channels:
            stages += [nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(inplace=True), SEBlock(cout, reduction)]
            cin = cout
        self.stages = nn.Sequential(*stages)
        self.out = nn.Conv2d(cin, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.stages(x))[:, 0]


class AngleHead(nn.Module):
    """2 hidden Conv1x1 -> ReLU, then Conv1x1 -> tanh heads for sin and cos."""

    def __init__(self, cin: int, hidden: int) -> None:
        super().__init__()
        self.hidden = nn.Sequential(nn.Conv2d(cin, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, hidden, 1), nn.ReLU(inplace=True))
        self.sin = nn.Conv2d(hidden, 1, 1)
        self.cos = nn.Conv2d(hidden, 1, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.hidden(x)
        return torch.tanh(self.sin(h))[:, 0], torch.tanh(self.cos(h))[:, 0]


class DistanceHead(nn.Module):
    """d = (d_scale * sigmoid(x) + d_offset) * d_b, in pixels of the input image."""

    def __init__(self, cin: int, hidden: int, d_base_px: float, d_scale: float, d_offset: float) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(cin, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 1, 1))
        self.d_base_px, self.d_scale, self.d_offset = d_base_px, d_scale, d_offset

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.d_scale * torch.sigmoid(self.net(x)[:, 0]) + self.d_offset
        return s * self.d_base_px


class ActionFieldNet(nn.Module):
    def __init__(self, config: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.config = config
        self.encoder = ResNet18Encoder(config.in_channels)
        self.decoder = ProgressiveDecoder(config.decoder_channels, config.in_channels)
        c = self.decoder.out_channels
        self.score_head = ScoreHead(c, config.score_channels, config.se_reduction)
        self.angle_head = AngleHead(c, config.angle_hidden)
        self.distance_head = DistanceHead(c, config.distance_hidden, config.d_base_px, config.d_scale, config.d_offset)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, rgb_uint8: torch.Tensor) -> dict[str, torch.Tensor]:
        """``rgb_uint8``: (B, C, H, W) values 0..255 (uint8 or float): RGB, then the height channel with
        ``height_input``, then the target mask (0 or 255) with ``target_input``."""
        x = rgb_uint8.float()
        parts = [(x[:, :3] / 255.0 - self.mean) / self.std]
        channel = 3
        if self.config.height_input:
            parts.append(x[:, channel : channel + 1] * (HEIGHT_INPUT_UNIT_M / HEIGHT_INPUT_SPAN_M))
            channel += 1
        if self.config.target_input:
            parts.append(x[:, channel : channel + 1] / 255.0 * 2.0 - 1.0)
        x = torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]
        feats = self.encoder(x)
        h = self.decoder(feats, x)
        sin, cos = self.angle_head(h)
        return {"score": self.score_head(h), "sin": sin, "cos": cos, "distance_px": self.distance_head(h)}


def height_channel(height_m: np.ndarray) -> np.ndarray:
    """The network's height channel (uint8, any shape) from heights above the table in metres."""
    return np.clip(np.round(np.asarray(height_m, np.float32) / HEIGHT_INPUT_UNIT_M), 0, 255).astype(np.uint8)


def with_target_input(net: ActionFieldNet) -> ActionFieldNet:
    """A target-conditioned copy of ``net``: the same function of the image, the target channel's weights zero.

    Training from a smoothing or fixed-target model then starts from what it knows and learns the
    target's part from nothing.
    """
    return _with_input(net, target_input=True)


def with_height_input(net: ActionFieldNet) -> ActionFieldNet:
    """A copy of ``net`` that also reads the height channel: the same function of the image at first, the
    height channel's weights zero."""
    if net.config.target_input and not net.config.height_input:
        raise ConfigError("a target-conditioned model cannot gain a height channel: its target channel comes last")
    return _with_input(net, height_input=True)


def without_height_input(net: ActionFieldNet) -> ActionFieldNet:
    """A copy of ``net`` that reads no height channel: what it computes for a cloth of height zero everywhere
    (a zero height enters the network as zero, so its weights add nothing), to start a colour-only run from."""
    if not net.config.height_input:
        return copy.deepcopy(net)
    out = ActionFieldNet(replace(net.config, height_input=False))
    own = out.state_dict()
    for key, value in net.state_dict().items():
        if own[key].shape != value.shape:  # the two layers that read the input, whose last channels are the image's
            height = value.shape[1] - 1 - int(net.config.target_input)  # RGB, height, then the target if any
            value = torch.cat([value[:, :height], value[:, height + 1 :]], dim=1)
        own[key] = value
    out.load_state_dict(own)
    return out


def _with_input(net: ActionFieldNet, **flags: bool) -> ActionFieldNet:
    """``net`` with the input channels ``flags`` turns on, appended after its own with zero weights."""
    config = replace(net.config, **flags)
    if config == net.config:
        return copy.deepcopy(net)
    out = ActionFieldNet(config)
    own = out.state_dict()
    for key, value in net.state_dict().items():
        if own[key].shape != value.shape:  # the first convolution and the decoder's last skip gain a channel
            widened = torch.zeros_like(own[key])
            widened[:, : value.shape[1]] = value
            value = widened
        own[key] = value
    out.load_state_dict(own)
    return out


def load_backbone_weights(net: ActionFieldNet, path: Path) -> list[str]:
    """Load a torchvision resnet18 state dict (file) into the encoder; returns the keys used."""
    try:
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise PolicyError(f"backbone weights {path} do not exist") from None
    except Exception as exc:
        raise PolicyError(f"backbone weights {path} could not be read: {exc}") from None
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    own = net.encoder.state_dict()
    usable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    if not usable:
        raise PolicyError(f"{path} holds no resnet18 encoder weights (expected torchvision's key names, e.g. layer1.0.conv1.weight)")
    net.encoder.load_state_dict(usable, strict=False)
    return sorted(usable)


def fold_batch_norm(net: nn.Module) -> int:
    """Fold every BatchNorm2d that follows a Conv2d into the convolution, in place; returns how many.

    For inference only (the network must be in eval mode): the folded
    convolution computes the same function with one pass over the data
    fewer per layer. Pairs are found as torchvision names them: ``convN`` /
    ``bnN`` attributes of one module, or consecutive entries of a Sequential.
    """
    if net.training:
        raise PolicyError("fold_batch_norm is for a network in eval mode (its batch statistics are frozen)")
    folded = 0
    for module in list(net.modules()):
        pairs: list[tuple[object, object]]
        if isinstance(module, nn.Sequential):
            pairs = [(i, i + 1) for i in range(len(module) - 1)]
        else:
            names = dict(module.named_children())
            pairs = [(n, "bn" + n[4:]) for n in names if n.startswith("conv") and "bn" + n[4:] in names]
        for conv_key, bn_key in pairs:
            conv, bn = _child(module, conv_key), _child(module, bn_key)
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                _set_child(module, conv_key, torch.nn.utils.fusion.fuse_conv_bn_eval(conv, bn))
                _set_child(module, bn_key, nn.Identity())
                folded += 1
    return folded


def _child(module: nn.Module, key: object) -> nn.Module:
    return module[key] if isinstance(key, int) else getattr(module, str(key))


def _set_child(module: nn.Module, key: object, child: nn.Module) -> None:
    if isinstance(key, int):
        module[key] = child
    else:
        setattr(module, str(key), child)
