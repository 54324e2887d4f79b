"""f_pe: the PointBERT point encoder, laid out as ULIP-2's so its checkpoints load strictly.

Parameter names mirror ``ULIP/models/pointbert/point_encoder.py`` (``PointTransformer``) and
``dvae.py`` (``Encoder``): ``encoder.first_conv.*``, ``reduce_dim``, ``cls_token``, ``cls_pos``,
``pos_embed.*``, ``blocks.blocks.{i}.{norm1,attn.qkv,attn.proj,norm2,mlp.fc1,mlp.fc2}``, ``norm``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from voxafford_core.modeling.config import PointEncoderConfig
from voxafford_core.modeling.state import load_state_strict
from voxafford_core.point_ops import farthest_point_sample, index_points, knn


class GroupDivider(nn.Module):
    """Farthest-point sampling of ``num_group`` centres, kNN grouping of ``group_size`` points."""

    def __init__(self, *, num_group: int, group_size: int) -> None:
        super().__init__()
        self.num_group = num_group
        self.group_size = group_size

    def forward(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``xyz (B, N, 3)`` -> ``(neighbourhood (B, G, M, 3) around centre, centre (B, G, 3))``."""
        centre = index_points(xyz, farthest_point_sample(xyz, self.num_group))
        idx = knn(centre, xyz, self.group_size)
        neighbourhood = index_points(xyz, idx) - centre.unsqueeze(2)
        return neighbourhood, centre


class GroupTokenizer(nn.Module):
    """The mini-PointNet that turns each group into one token (ULIP's ``Encoder``)."""

    def __init__(self, *, encoder_channel: int, input_dim: int = 3) -> None:
        super().__init__()
        self.encoder_channel = encoder_channel
        self.first_conv = nn.Sequential(
            nn.Conv1d(input_dim, 128, 1),
            nn.BatchNorm1d(128),
            nn.ReLU(inplace=True),
            nn.Conv1d(128, 256, 1),
        )
        self.second_conv = nn.Sequential(
            nn.Conv1d(512, 512, 1),
            nn.BatchNorm1d(512),
            nn.ReLU(inplace=True),
            nn.Conv1d(512, encoder_channel, 1),
        )

    def forward(self, groups: torch.Tensor) -> torch.Tensor:
        """``groups (B, G, M, 3)`` -> ``(B, G, encoder_channel)``."""
        b, g, m, c = groups.shape
        feat = self.first_conv(groups.reshape(b * g, m, c).transpose(1, 2))
        glob = feat.amax(dim=2, keepdim=True)
        feat = self.second_conv(torch.cat([glob.expand(-1, -1, m), feat], dim=1))
        return feat.amax(dim=2).reshape(b, g, self.encoder_channel)


class PointBERTMlp(nn.Module):
    def __init__(self, *, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class PointBERTAttention(nn.Module):
    def __init__(self, *, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=False)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = (
            self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        )
        out = torch.nn.functional.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class PointBERTBlock(nn.Module):
    def __init__(self, *, dim: int, num_heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = PointBERTAttention(dim=dim, num_heads=num_heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = PointBERTMlp(dim=dim, hidden=dim * 4)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class PointBERTTransformer(nn.Module):
    """ULIP's ``TransformerEncoder``: the position embedding is added before every block."""

    def __init__(self, *, dim: int, depth: int, num_heads: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            PointBERTBlock(dim=dim, num_heads=num_heads) for _ in range(depth)
        )

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x + pos)
        return x


class PointBERT(nn.Module):
    """f_pe. ``forward(points (B, N, 3))`` -> ``(tokens (B, 1 + G, trans_dim), centres (B, G, 3))``.

    The first token is the class token; the rest are one per FPS group, in FPS order.
    """

    def __init__(self, *, config: PointEncoderConfig) -> None:
        super().__init__()
        self.config = config
        dim = config.trans_dim
        self.group_divider = GroupDivider(num_group=config.num_group, group_size=config.group_size)
        self.encoder = GroupTokenizer(encoder_channel=config.encoder_dims)
        self.reduce_dim = nn.Linear(config.encoder_dims, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.cls_pos = nn.Parameter(torch.randn(1, 1, dim))
        self.pos_embed = nn.Sequential(nn.Linear(3, 128), nn.GELU(), nn.Linear(128, dim))
        self.blocks = PointBERTTransformer(dim=dim, depth=config.depth, num_heads=config.num_heads)
        self.norm = nn.LayerNorm(dim)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        neighbourhood, centre = self.group_divider(points)
        tokens = self.reduce_dim(self.encoder(neighbourhood))
        b = tokens.shape[0]
        x = torch.cat([self.cls_token.expand(b, -1, -1), tokens], dim=1)
        pos = torch.cat([self.cls_pos.expand(b, -1, -1), self.pos_embed(centre)], dim=1)
        return self.norm(self.blocks(x, pos)), centre


ULIP_PREFIXES = ("module.point_encoder.", "point_encoder.", "module.")


def load_ulip2_pointbert(module: PointBERT, path: str | Path) -> None:
    """Load a ULIP-2 PointBERT checkpoint strictly into ``module``.

    The file is a torch pickle read with ``weights_only=True`` (tensors and plain containers
    only, nothing executed); the state dict sits under ``'state_dict'`` or ``'model'`` (or is the
    top level) with a ``module.point_encoder.`` or ``point_encoder.`` prefix. Keys of other ULIP
    parts (``pc_projection``, text and image towers) are ignored; every PointBERT key must be
    present with the right shape.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"ULIP-2 PointBERT checkpoint {path} does not exist; set point_encoder.checkpoint"
        )
    blob = torch.load(path, map_location="cpu", weights_only=True)
    state = blob
    if isinstance(blob, dict):
        for key in ("state_dict", "model"):
            if key in blob and isinstance(blob[key], dict):
                state = blob[key]
                break
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a state dict, got {type(state).__name__}")
    wanted = set(module.state_dict())
    picked: dict[str, torch.Tensor] = {}
    for prefix in ULIP_PREFIXES:
        picked = {
            k[len(prefix) :]: v
            for k, v in state.items()
            if k.startswith(prefix) and k[len(prefix) :] in wanted
        }
        if picked:
            break
    if not picked:
        picked = {k: v for k, v in state.items() if k in wanted}
    load_state_strict(module, picked, source=str(path))
