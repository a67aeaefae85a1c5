"""Discrete-token VLA (OpenVLA-OFT style): a chunk of H x A action tokens decoded in parallel, each a
categorical over ``n_bins`` uniform bins of the normalised range [-1, 1].

Evaluation decodes each token greedily by one of ``DECODE_RULES``: ``argmax`` (OpenVLA's rule, the most
likely bin), ``smoothed`` (the most likely bin after smoothing the distribution over neighbouring bins
with a Gaussian of ``decode_sigma`` bins: the mode of a kernel density estimate, which does not jump
between the spikes of a ragged 256-way histogram) or ``mean`` (the expected bin centre).

Log-probabilities, entropies and KLs are those of the *tempered* distribution softmax(logits / T) that
the tokens were sampled from (T = 1.6 for rollouts, as in SimpleVLA-RL), so the trainer's confidence
(Eq. 3) and importance ratios use the sampling distribution itself.

What the trainer scores can be restricted to what the environment acts on (``acted_dims``): the tokens
of dimensions the controller never reads (roll and pitch here) carry only sampling noise, and the
gripper, which the environment reads as its sign, can be scored as that sign (``gripper_sign``: the
log-probability of the sampled token's half of the bins, log sum_{b: sign(b) = sign(a)} p_b).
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
    # the dimensions whose tokens the trainer scores (log_prob, entropy, kl); None: all of them
    acted_dims: tuple | None = None
    gripper_dim: int | None = None  # with gripper_sign: this dimension is scored as the sign of its action
    gripper_sign: bool = False

    def __post_init__(self):
        check_execute(self.execute, self.horizon)
        if self.acted_dims is not None and (not self.acted_dims or
                                            any(not 0 <= d < self.action_dim for d in self.acted_dims)):
            raise ValueError(f"acted_dims must be a non-empty tuple of dimensions in 0..{self.action_dim - 1}, "
                             f"got {self.acted_dims!r}")
        if self.gripper_sign and (self.gripper_dim is None or not 0 <= self.gripper_dim < self.action_dim
                                  or self.n_bins % 2):
            raise ValueError(f"gripper_sign needs gripper_dim in 0..{self.action_dim - 1} and an even n_bins, "
                             f"got gripper_dim={self.gripper_dim!r}, n_bins={self.n_bins}")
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

    def _scored_index(self):
        """Indices of the scored tokens: those of the executed actions (the first ``executed`` of the chunk;
        tokens are action-major) in the ``acted_dims``. Tokens never executed, or of dimensions the
        environment ignores, are not part of what the trainer scores or updates."""
        dims = range(self.action_dim) if self.acted_dims is None else sorted(self.acted_dims)
        return [h * self.action_dim + d for h in range(self.executed) for d in dims]

    def _executed_tokens(self, x):
        idx = self._scored_index()
        if idx == list(range(len(idx))):  # a prefix: a slice (the default, and the cheaper op)
            return x[:, : len(idx)]
        return x[:, jnp.asarray(idx)]

    def _scored_logp(self, logp_all):
        """Per-token log-probabilities over what is scored: (B, L, n_bins) -> (B, L', n_bins), with the
        gripper's tokens (under ``gripper_sign``) as two classes (open, closed), the other slots at a log-prob
        so low that they weigh nothing (finite, so that entropies and KLs have finite gradients)."""
        logp_all = self._executed_tokens(logp_all)
        if not self.gripper_sign:
            return logp_all
        half = self.n_bins // 2
        two = jnp.stack([jax.nn.logsumexp(logp_all[..., :half], -1), jax.nn.logsumexp(logp_all[..., half:], -1)], -1)
        two = jnp.concatenate([two, jnp.full(two.shape[:-1] + (self.n_bins - 2,), -1e9)], -1)
        return jnp.where(self._gripper_tokens()[None, :, None], two, logp_all)

    def _scored_tokens(self, tokens):
        """Sampled tokens of what is scored; a gripper token (under ``gripper_sign``) becomes its class."""
        tokens = self._executed_tokens(tokens)
        if not self.gripper_sign:
            return tokens
        return jnp.where(self._gripper_tokens()[None], (tokens >= self.n_bins // 2).astype(tokens.dtype), tokens)

    def _gripper_tokens(self):
        return jnp.asarray([i % self.action_dim == self.gripper_dim for i in self._scored_index()])

    @property
    def network(self):
        """The Flax module behind the policy (for tools that inspect its features)."""
        return self._net

    def init(self, rng, obs_spec):
        # one jit: run eagerly, every initializer of a distinct shape compiles on its own (~10 s on CPU)
        return jax.jit(self._net.init)(rng, dummy_obs(obs_spec))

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
        aux = SampleAux(tokens=tokens, temperature=temp)
        return self._chunk(tokens), aux.replace(log_prob=self._token_logp(logp_all, tokens))

    def _token_logp(self, logp_all, tokens):
        scored = self._scored_logp(logp_all)
        return jnp.take_along_axis(scored, self._scored_tokens(tokens)[..., None], axis=-1)[..., 0]

    def log_prob(self, params, obs, aux: SampleAux):
        """(B, L'): the scored tokens' log-probabilities (executed actions, ``acted_dims``)."""
        return self._token_logp(self._tempered_logp(params, obs, aux.temperature), aux.tokens)

    def entropy(self, params, obs, aux: SampleAux):
        logp_all = self._scored_logp(self._tempered_logp(params, obs, aux.temperature))
        return -jnp.sum(jnp.exp(logp_all) * logp_all, axis=-1)

    def kl(self, params, ref_params, obs, aux: SampleAux):
        """Exact per-token KL(pi_theta || pi_ref) of the tempered categoricals (scored tokens)."""
        lp = self._scored_logp(self._tempered_logp(params, obs, aux.temperature))
        lq = self._scored_logp(self._tempered_logp(ref_params, obs, aux.temperature))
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
