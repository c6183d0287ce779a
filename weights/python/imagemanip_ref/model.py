"""imagemanip-v1 as a PyTorch nn.Module whose state_dict has exactly the names and
shapes of ../shared/spec/model-v1.md (the Rust contract in weights/src/contract.rs).
Only torch is needed (no torchvision): the encoder is ResNet-18 in torchvision's
layout, written out."""

import json

import torch
from torch import nn

DEFAULT_CONFIG = {
    "version": "imagemanip-v1",
    "input_hw": [256, 256],
    "mean": [0.485, 0.456, 0.406],
    "std": [0.229, 0.224, 0.225],
    "decoder_channels": [256, 128, 64, 32, 16],
    "head_hidden": 64,
    "policy_hidden": 128,
    "z_dim": 10,
    "num_proposals": 100,
    "fusion_strides": [8, 16, 32],
    "fusion_min_votes": 0.25,
    "view_grid": {"azimuth_deg": [-20.0, 20.0], "altitude_deg": [-20.0, 20.0], "cells": [3, 3], "distance_m": [0.30, 0.50]},
    "leaky_slope": 0.01,
}

ENCODER_CHANNELS = [64, 64, 128, 256, 512]  # s2, s4, s8, s16, s32


def config_with(**over):
    c = json.loads(json.dumps(DEFAULT_CONFIG))
    c.update(over)
    return c


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.downsample is None else self.downsample(x)))


class Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        chans = [64, 128, 256, 512]
        cin = 64
        for i, c in enumerate(chans):
            stride = 1 if i == 0 else 2
            setattr(self, f"layer{i + 1}", nn.Sequential(BasicBlock(cin, c, stride), BasicBlock(c, c, 1)))
            cin = c

    def forward(self, x):
        s2 = torch.relu(self.bn1(self.conv1(x)))
        s4 = self.layer1(self.maxpool(s2))
        s8 = self.layer2(s4)
        s16 = self.layer3(s8)
        s32 = self.layer4(s16)
        return [s2, s4, s8, s16, s32]


def conv_bn_relu(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class DecoderBlock(nn.Module):
    def __init__(self, cin, skip, cout):
        super().__init__()
        self.conv1 = conv_bn_relu(cin + skip, cout)
        self.conv2 = conv_bn_relu(cout, cout)

    def forward(self, x, skip=None):
        x = nn.functional.interpolate(x, scale_factor=2, mode="nearest")
        if skip is not None:
            x = torch.cat([x, skip], dim=1)
        return self.conv2(self.conv1(x))


class Decoder(nn.Module):
    def __init__(self, widths):
        super().__init__()
        skips = [ENCODER_CHANNELS[3], ENCODER_CHANNELS[2], ENCODER_CHANNELS[1], ENCODER_CHANNELS[0], 0]
        ins = [ENCODER_CHANNELS[4]] + list(widths[:4])
        self.blocks = nn.ModuleList(DecoderBlock(ins[i], skips[i], widths[i]) for i in range(5))

    def forward(self, feats):
        s2, s4, s8, s16, s32 = feats
        x = s32
        for blk, skip in zip(self.blocks, [s16, s8, s4, s2, None]):
            x = blk(x, skip)
        return x


def pixel_head(f, hidden, slope):
    return nn.Sequential(nn.Conv2d(f, hidden, 1), nn.LeakyReLU(slope), nn.Conv2d(hidden, 1, 1))


class ImageManipV1(nn.Module):
    """The network; `forward_single` runs encoder, decoder and pixel heads on a view."""

    def __init__(self, config=None):
        super().__init__()
        c = config or DEFAULT_CONFIG
        self.config = c
        f = c["decoder_channels"][4]
        s = c["leaky_slope"]
        ph = c["policy_hidden"]
        self.encoder = Encoder()
        self.decoder = Decoder(c["decoder_channels"])
        self.depth_head = pixel_head(f, c["head_hidden"], s)
        self.affordance_head = pixel_head(f, c["head_hidden"], s)
        self.view_scorer = nn.Sequential(
            nn.Linear(ENCODER_CHANNELS[4] + f + 8, ph), nn.LeakyReLU(s), nn.Linear(ph, ph // 2), nn.LeakyReLU(s), nn.Linear(ph // 2, 1)
        )
        self.fusion = nn.ModuleDict(
            {f"s{st}": nn.Conv2d(2 * ENCODER_CHANNELS[{8: 2, 16: 3, 32: 4}[st]], ENCODER_CHANNELS[{8: 2, 16: 3, 32: 4}[st]], 1) for st in c["fusion_strides"]}
        )
        self.actor = nn.Sequential(nn.Linear(f + c["z_dim"], ph), nn.LeakyReLU(s), nn.Linear(ph, 6))
        self.critic = nn.Sequential(nn.Linear(f + 6, ph), nn.LeakyReLU(s), nn.Linear(ph, 1))

    def forward_single(self, x):
        p = self.decoder(self.encoder(x))
        depth = nn.functional.softplus(self.depth_head(p))
        affordance = torch.sigmoid(self.affordance_head(p))
        return depth, affordance


F32_IN_HALF = (".running_mean", ".running_var")


def export_safetensors(model, path, trained, provenance, half=False):
    """The runtime's format: the state_dict (BatchNorm counters dropped) with the
    config, `trained` and provenance in the metadata. `half`: f16, except BatchNorm's
    running statistics, which stay f32 (a trained variance can exceed f16's 65504, and
    the runtime folds them into the convs); a value that f16 cannot hold is an error."""
    from safetensors.torch import save_file

    sd = {k: v.detach().contiguous() for k, v in model.state_dict().items() if not k.endswith(".num_batches_tracked")}
    if half:
        out = {}
        for k, v in sd.items():
            if k.endswith(F32_IN_HALF):
                out[k] = v.float()
                continue
            h = v.half()
            if not torch.isfinite(h).all():
                raise ValueError(f"{k}: values up to {v.abs().max().item():.4g} do not fit in f16")
            out[k] = h
        sd = out
    meta = {
        "imagemanip.config": json.dumps(model.config),
        "imagemanip.trained": "true" if trained else "false",
        "imagemanip.provenance": provenance,
    }
    save_file(sd, path, metadata=meta)
