"""The shared VLA backbone: image, instruction and proprio encoders fused by a transformer whose
learned query tokens become the action head's features (one per action token or per chunk). When the
observation carries a ``wrist_image`` (``env.wrist_camera``), a second conv stack of the same shape
encodes it into tokens of its own beside the agent view's, as OpenVLA-OFT and pi0 do on LIBERO."""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

SIZES = {
    # width, transformer layers, heads, conv channels
    "tiny": dict(width=32, layers=1, heads=2, channels=(8, 16)),
    "small": dict(width=128, layers=2, heads=4, channels=(16, 32, 64)),
    "base": dict(width=256, layers=6, heads=8, channels=(32, 64, 128)),
}


MAX_KEYPOINTS = 64
OBJECT_DIMS = 6  # xyz of the current plan step's two objects (demos.py, ``objects``)


@dataclasses.dataclass(frozen=True)
class BackboneConfig:
    size: str = "tiny"
    vocab_size: int = 64
    n_queries: int = 56
    keypoints: int = 0  # spatial-softmax keypoint tokens (0: none, the patch tokens alone)

    def __post_init__(self):
        if self.size not in SIZES:
            raise ValueError(f"policy.size must be one of {list(SIZES)}, got {self.size!r}")
        if not 0 <= self.keypoints <= MAX_KEYPOINTS:
            raise ValueError(f"policy.keypoints must be in 0..{MAX_KEYPOINTS}, got {self.keypoints}")

    @property
    def dims(self) -> dict:
        return SIZES[self.size]


class Block(nn.Module):
    width: int
    heads: int

    @nn.compact
    def __call__(self, x, mask):
        h = nn.LayerNorm()(x)
        h = nn.MultiHeadDotProductAttention(num_heads=self.heads)(h, h, mask=mask)
        x = x + h
        h = nn.LayerNorm()(x)
        h = nn.Dense(4 * self.width)(h)
        return x + nn.Dense(self.width)(nn.gelu(h))


class SpatialSoftmax(nn.Module):
    """Expected image coordinates (x, y in [-1, 1]) of ``n`` learned feature maps, each a softmax over
    positions (Levine et al. 2016, "End-to-end training of deep visuomotor policies"). A coordinate is
    a weighted mean over the whole map, so it resolves positions finer than one stride-2 patch token,
    which is what grasping a 2-pixel cube needs (experiments/LOG.md, "Why cubes are missed")."""

    n: int

    @nn.compact
    def __call__(self, feat):  # (B, h, w, C) -> (B, n, 2)
        logits = nn.Conv(self.n, (1, 1))(feat)
        b, h, w, _ = logits.shape
        log_t = self.param("log_temperature", nn.initializers.zeros, ())
        p = jax.nn.softmax(logits.reshape(b, h * w, self.n) / jnp.exp(log_t), axis=1)
        ys, xs = jnp.meshgrid(jnp.linspace(-1.0, 1.0, h), jnp.linspace(-1.0, 1.0, w), indexing="ij")
        grid = jnp.stack([xs.ravel(), ys.ravel()], -1)  # (h * w, 2)
        return jnp.einsum("bpk,pc->bkc", p, grid)


def encode_image(image, channels, width):
    """Stride-2 convolutions, then one token per cell of the last map: (tokens (B, n, width), the
    first, half-resolution feature map (where keypoints are found)). Called inside a compact module,
    its layers are that module's (the agent view's stay where every shipped base has them)."""
    img = image.astype(jnp.float32) / 255.0 - 0.5
    for i, c in enumerate(channels):
        img = nn.gelu(nn.Conv(c, (3, 3), strides=2)(img))
        if i == 0:
            half_res = img
    return nn.Dense(width)(img.reshape(img.shape[0], -1, img.shape[-1])), half_res


class ImageEncoder(nn.Module):
    """``encode_image`` in a scope of its own (the wrist view's weights)."""

    channels: tuple
    width: int

    @nn.compact
    def __call__(self, image):
        return encode_image(image, self.channels, self.width)


class Backbone(nn.Module):
    cfg: BackboneConfig

    @nn.compact
    def __call__(self, obs: dict, all_tokens: bool = False):
        """(B, n_queries, width) query features; with ``all_tokens``, (every token (B, S, width), valid (B, S))."""
        d = self.cfg.dims
        w = d["width"]
        img_tok, half_res = encode_image(obs["image"], d["channels"], w)
        img_tok = img_tok + self.param("img_pos", nn.initializers.normal(0.02), img_tok.shape[1:])
        if "wrist_image" in obs:
            wrist_tok, _ = ImageEncoder(d["channels"], w, name="wrist_encoder")(obs["wrist_image"])
            wrist_tok = wrist_tok + self.param("wrist_pos", nn.initializers.normal(0.02), wrist_tok.shape[1:])
            img_tok = jnp.concatenate([img_tok, wrist_tok], axis=1)
        if self.cfg.keypoints:
            feat = nn.gelu(nn.Conv(d["channels"][min(1, len(d["channels"]) - 1)], (3, 3))(half_res))
            kp = SpatialSoftmax(self.cfg.keypoints)(feat)  # (B, K, 2)
            kp_tok = nn.Dense(w)(kp) + self.param("kp_embed", nn.initializers.normal(0.02), (self.cfg.keypoints, w))
            img_tok = jnp.concatenate([img_tok, kp_tok], axis=1)
        instr = obs["instruction"]
        lang = nn.Embed(self.cfg.vocab_size, w)(instr)
        lang = lang + self.param("lang_pos", nn.initializers.normal(0.02), (instr.shape[-1], w))
        prop = nn.Dense(w)(nn.gelu(nn.Dense(w)(obs["proprio"])))[:, None]
        queries = jnp.broadcast_to(self.param("queries", nn.initializers.normal(0.02), (self.cfg.n_queries, w)),
                                   (img_tok.shape[0], self.cfg.n_queries, w))
        x = jnp.concatenate([img_tok, lang, prop, queries], axis=1)
        # Padding words (id 0) are never attended to.
        valid = jnp.concatenate([jnp.ones(img_tok.shape[:2], bool), instr != 0,
                                 jnp.ones(prop.shape[:2], bool), jnp.ones(queries.shape[:2], bool)], axis=1)
        mask = nn.make_attention_mask(jnp.ones_like(valid), valid)
        for _ in range(d["layers"]):
            x = Block(w, d["heads"])(x, mask)
        if all_tokens:
            # every token (per-token LayerNorm, so the same parameters as the queries-only output) and which
            # may be attended to: what a cross-attending action expert reads (flow.ActionExpert)
            return nn.LayerNorm()(x), valid
        return nn.LayerNorm()(x[:, -self.cfg.n_queries:])


class ObjectHead(nn.Module):
    """Predicts the standardised positions of the plan step's objects (OBJECT_DIMS) from the mean of the
    backbone's query tokens. Trained only as an auxiliary SFT loss (``policy.object_aux``): behaviour
    cloning alone learns to discard where the object is (experiments/LOG.md, "Why cubes are missed"), and this
    loss makes the features the action head reads carry it."""

    @nn.compact
    def __call__(self, feat):  # (B, n_queries, width) -> (B, OBJECT_DIMS)
        return nn.Dense(OBJECT_DIMS)(nn.gelu(nn.Dense(feat.shape[-1])(feat.mean(1))))


def object_aux_loss(pred, target):
    """Mean squared error of the standardised positions (the auxiliary term of ``sft_loss``)."""
    return jnp.mean(jnp.square(pred - target))
