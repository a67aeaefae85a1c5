"""Discrete-token VLA (OpenVLA-OFT style): a chunk of H x A action tokens decoded in parallel, each a
categorical over ``n_bins`` uniform bins of the normalised range [-1, 1].

Evaluation decodes each token greedily by one of ``DECODE_RULES``: ``argmax`` (OpenVLA's rule, the most
likely bin), ``smoothed`` (the most likely bin after smoothing the distribution over neighbouring bins
with a Gaussian of ``decode_sigma`` bins: the mode of a kernel density estimate, which does not jump
between the spikes of a ragged 256-way histogram) or ``mean`` (the expected bin centre).

Log-probabilities, entropies and KLs are those of the *tempered* distribution softmax(logits / T) that
the tokens were sampled from (T = 1.6 for rollouts, as in SimpleVLA-RL), so the trainer's confidence
(Eq. 3) and importance ratios use the sampling distribution itself.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import flax.linen as nn

from t2vla_jax.policies.backbone import Backbone, BackboneConfig, ObjectHead, object_aux_loss
from t2vla_jax.policies.base import SampleAux, check_execute, dummy_obs


DECODE_RULES = ("argmax", "smoothed", "mean")


def parse_decode_rule(rule: str) -> tuple[str, float | None]:
    """``argmax``, ``mean`` or ``smoothed[:SIGMA]`` (as scripts take it) -> (rule, sigma or None)."""
    name, _, sigma = rule.partition(":")
    if name not in DECODE_RULES:
        raise ValueError(f"decoding rule must be one of {list(DECODE_RULES)} (smoothed:SIGMA for a width), got {rule!r}")
    if sigma and name != "smoothed":
        raise ValueError(f"only 'smoothed' takes a width, got {rule!r}")
    return name, (float(sigma) if sigma else None)


def tokens_to_actions(tokens: jax.Array, n_bins: int) -> jax.Array:
    """Bin index -> bin centre in [-1, 1]."""
    return -1.0 + (2.0 * tokens.astype(jnp.float32) + 1.0) / n_bins


def actions_to_tokens(actions: jax.Array, n_bins: int) -> jax.Array:
    """Normalised action in [-1, 1] -> bin index (values outside are clipped to the end bins)."""
    idx = jnp.floor((jnp.clip(actions, -1.0, 1.0) + 1.0) / 2.0 * n_bins)
    return jnp.clip(idx, 0, n_bins - 1).astype(jnp.int32)


class _Net(nn.Module):
    cfg: BackboneConfig
    n_bins: int
    object_head: bool = False

    @nn.compact
    def __call__(self, obs):
        """(logits (B, H * A, n_bins), predicted object positions (B, OBJECT_DIMS) or None)."""
        feat = Backbone(self.cfg)(obs)
        objects = ObjectHead(name="object_head")(feat) if self.object_head else None
        return nn.Dense(self.n_bins)(feat), objects


@dataclasses.dataclass(frozen=True)
class DiscretePolicy:
    horizon: int = 8
    action_dim: int = 7
    n_bins: int = 256
    size: str = "tiny"
    vocab_size: int = 64
    keypoints: int = 0  # spatial-softmax keypoint tokens (backbone.SpatialSoftmax)
    decode: str = "argmax"  # greedy decoding rule, one of DECODE_RULES
    decode_sigma: float = 2.0  # smoothing width in bins, for decode="smoothed"
    object_aux: float = 0.0  # weight of the auxiliary object-position loss in sft_loss (0: no head)
    execute: int | None = None  # actions of each chunk executed before re-planning (None: all; base.executed)

    def __post_init__(self):
        check_execute(self.execute, self.horizon)
        if self.n_bins < 2 or self.horizon < 1 or self.action_dim < 1:
            raise ValueError(f"policy needs n_bins >= 2, horizon >= 1, action_dim >= 1; got {self}")
        if self.decode not in DECODE_RULES:
            raise ValueError(f"policy.decode must be one of {list(DECODE_RULES)}, got {self.decode!r}")
        if not self.decode_sigma > 0:
            raise ValueError(f"policy.decode_sigma must be > 0, got {self.decode_sigma}")
        if not self.object_aux >= 0:
            raise ValueError(f"policy.object_aux must be >= 0 (0: off), got {self.object_aux}")
        object.__setattr__(self, "_net", _Net(BackboneConfig(self.size, self.vocab_size, self.n_tokens, self.keypoints),
                                              self.n_bins, self.object_aux > 0))

    @property
    def n_tokens(self) -> int:
        return self.horizon * self.action_dim

    @property
    def executed(self) -> int:
        return check_execute(self.execute, self.horizon)

    def _executed_tokens(self, x):
        """The tokens of the executed actions (the first ``executed`` of the chunk; tokens are action-major):
        those never executed are not part of what the trainer scores or updates."""
        return x[:, : self.executed * self.action_dim]

    def init(self, rng, obs_spec):
        return self._net.init(rng, dummy_obs(obs_spec))

    def logits(self, params, obs):
        return self._net.apply(params, obs)[0]

    def _tempered_logp(self, params, obs, temperature):
        t = jnp.asarray(temperature, jnp.float32).reshape(-1, 1, 1)
        return jax.nn.log_softmax(self.logits(params, obs) / t, axis=-1)

    def _chunk(self, tokens):
        return tokens_to_actions(tokens, self.n_bins).reshape(tokens.shape[0], self.horizon, self.action_dim)

    def sample(self, params, obs, rng, temperature):
        batch = obs["proprio"].shape[0]
        temp = jnp.broadcast_to(jnp.asarray(temperature, jnp.float32), (batch,))
        logp_all = self._tempered_logp(params, obs, temp)
        tokens = jax.random.categorical(rng, logp_all, axis=-1).astype(jnp.int32)
        logp = jnp.take_along_axis(logp_all, tokens[..., None], axis=-1)[..., 0]
        return self._chunk(tokens), SampleAux(tokens=tokens, temperature=temp, log_prob=self._executed_tokens(logp))

    def log_prob(self, params, obs, aux: SampleAux):
        """(B, executed * A): the executed tokens' log-probabilities."""
        logp_all = self._tempered_logp(params, obs, aux.temperature)
        return self._executed_tokens(jnp.take_along_axis(logp_all, aux.tokens[..., None], axis=-1)[..., 0])

    def entropy(self, params, obs, aux: SampleAux):
        logp_all = self._executed_tokens(self._tempered_logp(params, obs, aux.temperature))
        return -jnp.sum(jnp.exp(logp_all) * logp_all, axis=-1)

    def kl(self, params, ref_params, obs, aux: SampleAux):
        """Exact per-token KL(pi_theta || pi_ref) of the tempered categoricals (executed tokens)."""
        lp = self._executed_tokens(self._tempered_logp(params, obs, aux.temperature))
        lq = self._executed_tokens(self._tempered_logp(ref_params, obs, aux.temperature))
        return jnp.sum(jnp.exp(lp) * (lp - lq), axis=-1)

    def greedy(self, params, obs):
        return self.decode_logits(self.logits(params, obs))

    def decode_logits(self, logits):
        """(B, H * A, n_bins) logits -> (B, H, A) chunk by the greedy rule ``self.decode``."""
        if self.decode == "mean":
            centres = tokens_to_actions(jnp.arange(self.n_bins), self.n_bins)
            mean = jnp.sum(jax.nn.softmax(logits, axis=-1) * centres, axis=-1)
            return mean.reshape(logits.shape[0], self.horizon, self.action_dim)
        if self.decode == "smoothed":
            # A (bins x bins) Gaussian matrix: 256^2 multiply-adds per token, cheaper than a conv here.
            logits = jnp.log(jax.nn.softmax(logits, axis=-1) @ self._smoothing_kernel() + 1e-30)
        return self._chunk(jnp.argmax(logits, axis=-1).astype(jnp.int32))

    def _smoothing_kernel(self):
        idx = jnp.arange(self.n_bins, dtype=jnp.float32)
        return jnp.exp(-0.5 * ((idx[:, None] - idx[None, :]) / self.decode_sigma) ** 2)

    def sft_loss(self, params, batch):
        """Cross-entropy over bins of the demonstrated chunk ``batch['actions']`` (B, H, A) in [-1, 1]; with
        ``object_aux`` > 0, plus that weight times the object-position error (needs ``batch['objects']``)."""
        target = actions_to_tokens(batch["actions"].reshape(batch["actions"].shape[0], -1), self.n_bins)
        logits, objects = self._net.apply(params, batch["obs"])
        logp_all = jax.nn.log_softmax(logits, axis=-1)
        loss = -jnp.mean(jnp.take_along_axis(logp_all, target[..., None], axis=-1))
        if self.object_aux > 0:
            loss = loss + self.object_aux * object_aux_loss(objects, batch["objects"])
        return loss
